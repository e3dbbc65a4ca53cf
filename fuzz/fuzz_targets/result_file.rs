#![no_main]
//! Fuzz target `result_file`: see `handtree_fuzz::run`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| handtree_fuzz::run("result_file", data));
