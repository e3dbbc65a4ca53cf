#![no_main]
//! Fuzz target `run_config_toml`: see `handtree_fuzz::run`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| handtree_fuzz::run("run_config_toml", data));
