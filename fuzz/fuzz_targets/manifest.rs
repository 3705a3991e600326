#![no_main]
//! Fuzz target `manifest`: see `hcswarm_tests::fuzz::manifest`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| hcswarm_tests::fuzz::manifest(data));
