//! libFuzzer entry for `madiff_fuzz::targets::experiment_toml`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    madiff_fuzz::targets::experiment_toml(data);
});
