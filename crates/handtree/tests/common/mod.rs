//! Helpers shared by the binary's integration tests.

use std::path::Path;
use std::process::{Command, Output};
use std::time::{Duration, Instant};

/// Runs the `handtree` binary with `args`.
pub fn handtree(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_handtree")).args(args).output().expect("binary runs")
}

/// The process's standard error as text.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Asserts success, showing both streams otherwise.
#[allow(dead_code)]
pub fn ok(o: &Output) {
    assert!(o.status.success(), "stderr: {}\nstdout: {}", stderr(o), String::from_utf8_lossy(&o.stdout));
}

/// Waits (at most 120 s) until a run folder holds its first checkpoint.
#[allow(dead_code)]
pub fn wait_for_checkpoint(run: &Path) {
    let start = Instant::now();
    while !run.join("checkpoint.safetensors").exists() {
        assert!(start.elapsed() < Duration::from_secs(120), "no checkpoint appeared in {}", run.display());
        std::thread::sleep(Duration::from_millis(2));
    }
}
