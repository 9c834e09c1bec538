//! libFuzzer entry for `madiff_fuzz::targets::pth_pickle`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    madiff_fuzz::targets::pth_pickle(data);
});
