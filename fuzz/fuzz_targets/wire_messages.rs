#![no_main]
//! Fuzz target `wire_messages`: see `hcswarm_tests::fuzz::wire_messages`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| hcswarm_tests::fuzz::wire_messages(data));
