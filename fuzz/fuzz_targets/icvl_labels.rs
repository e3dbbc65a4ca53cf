#![no_main]
//! Fuzz target `icvl_labels`: see `handtree_fuzz::run`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| handtree_fuzz::run("icvl_labels", data));
