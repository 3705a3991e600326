#![no_main]
//! Fuzz target `epuck_packets`: see `hcswarm_tests::fuzz::epuck_packets`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| hcswarm_tests::fuzz::epuck_packets(data));
