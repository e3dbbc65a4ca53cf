#![no_main]
//! Fuzz target `msra_bin`: see `handtree_fuzz::run`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| handtree_fuzz::run("msra_bin", data));
