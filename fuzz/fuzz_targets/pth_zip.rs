//! libFuzzer entry for `madiff_fuzz::targets::pth_zip`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    madiff_fuzz::targets::pth_zip(data);
});
