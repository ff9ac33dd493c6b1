#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| taco_fuzz::mcap_index::run(data));
