#![no_main]
//! Fuzz target `nyu_mat`: see `handtree_fuzz::run`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| handtree_fuzz::run("nyu_mat", data));
