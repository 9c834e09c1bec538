//! libFuzzer entry for `madiff_fuzz::targets::safetensors`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    madiff_fuzz::targets::safetensors(data);
});
