#![no_main]
//! Fuzz target `centres`: see `handtree_fuzz::run`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| handtree_fuzz::run("centres", data));
