#![no_main]
//! Fuzz target `hands2017_annotation`: see `handtree_fuzz::run`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| handtree_fuzz::run("hands2017_annotation", data));
