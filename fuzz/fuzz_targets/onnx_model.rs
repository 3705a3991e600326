#![no_main]
//! Fuzz target `onnx_model`: see `hcswarm_tests::fuzz::onnx_model`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| hcswarm_tests::fuzz::onnx_model(data));
