#![no_main]
//! Fuzz target `msra_joints`: see `handtree_fuzz::run`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| handtree_fuzz::run("msra_joints", data));
