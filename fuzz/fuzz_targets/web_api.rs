#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| taco_fuzz::web_api::run(data));
