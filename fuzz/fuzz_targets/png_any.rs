#![no_main]
//! Fuzz target `png_any`: see `handtree_fuzz::run`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| handtree_fuzz::run("png_any", data));
