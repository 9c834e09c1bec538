//! libFuzzer entry for `madiff_fuzz::targets::oct`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    madiff_fuzz::targets::oct(data);
});
