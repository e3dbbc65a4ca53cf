#![no_main]
//! Fuzz target `camera_toml`: see `handtree_fuzz::run`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| handtree_fuzz::run("camera_toml", data));
