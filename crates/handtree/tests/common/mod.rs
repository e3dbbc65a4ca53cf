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

/// Asserts a refusal: exit code 2, a message on stderr holding every one of `needles`, and no
/// panic.
#[allow(dead_code)]
pub fn refused(o: &Output, needles: &[&str]) {
    let err = stderr(o);
    assert_eq!(o.status.code(), Some(2), "stderr: {err}");
    for n in needles {
        assert!(err.contains(n), "{n:?} not in {err:?}");
    }
    assert!(!err.contains("panicked"), "{err}");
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

/// A port nobody listens on (the OS's choice).
#[allow(dead_code)]
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A tiny run (30 steps) and a `frames`-frame synthetic sequence (seed 5, 30 frames/s) in
/// `dir`: the run folder and the sequence's frame folder.
#[allow(dead_code)]
pub fn live_fixtures(dir: &Path, frames: usize) -> (String, String) {
    let (run, seq) = (dir.join("run"), dir.join("seq"));
    ok(&handtree(&["train", "--preset", "tiny", "--steps", "30", "--out", run.to_str().unwrap()]));
    let frames = frames.to_string();
    ok(&handtree(&[
        "synth",
        "--sequence",
        "--count",
        "0",
        "--test",
        &frames,
        "--seed",
        "5",
        "--out",
        seq.to_str().unwrap(),
    ]));
    (run.to_str().unwrap().to_string(), seq.join("test").to_str().unwrap().to_string())
}

/// Replays `frames` (a folder) through `handtree live` with `run`, every frame (`--fps 0`),
/// recording into `record`: the reference a camera source's recording is compared with.
#[allow(dead_code)]
pub fn plain_replay(run: &Path, frames: &Path, port: &str, record: &Path) {
    let (run, frames, record) = (run.to_str().unwrap(), frames.to_str().unwrap(), record.to_str().unwrap());
    ok(&handtree(&[
        "live", "--model", run, "--source", frames, "--fps", "0", "--port", port, "--record", record,
    ]));
}

/// Asserts that two `handtree live --record` folders predicted the same frames line for line
/// (and a hand in most of them): `what` gave the frames it was recorded with.
#[allow(dead_code)]
pub fn assert_same_predictions(a: &Path, b: &Path, what: &str) {
    let lines = |d: &Path| -> Vec<String> {
        std::fs::read_to_string(d.join("predictions_uvd.txt")).unwrap().lines().map(str::to_string).collect()
    };
    let (a, b) = (lines(a), lines(b));
    assert!(a.len() > 40, "a hand in most frames: {}", a.len());
    let first_difference = a.iter().zip(&b).position(|(x, y)| x != y);
    assert!(
        a.len() == b.len() && first_difference.is_none(),
        "{what} gives the frames it was recorded with: {} and {} predicted frames, first difference at {first_difference:?}",
        a.len(),
        b.len()
    );
}

/// A 320x240 camera file in `dir`, for the sources' "a camera of another size is refused".
#[allow(dead_code)]
pub fn small_camera(dir: &Path) -> std::path::PathBuf {
    let cam = dir.join("small.toml");
    std::fs::write(&cam, "fx = 300.0\nfy = 300.0\ncx = 160.0\ncy = 120.0\nwidth = 320\nheight = 240\n")
        .unwrap();
    cam
}

/// Writes the first line of `src` to `dir/name` and returns its path: the real NYU frame's
/// line of a shipped ground truth or result file.
#[allow(dead_code)]
pub fn first_line_of(src: &Path, dir: &Path, name: &str) -> std::path::PathBuf {
    let text = std::fs::read_to_string(src).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, format!("{}\n", text.lines().next().unwrap())).unwrap();
    path
}
