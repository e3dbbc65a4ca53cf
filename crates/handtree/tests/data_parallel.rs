//! Data-parallel training through the binary (`--nproc`, and ranks started by hand with
//! torchrun's environment, as on several machines), on the `tiny` preset over Gloo on
//! loopback: two ranks take the steps of one process; kill -9 and --resume continue exactly; a
//! rank that dies or hangs stops the other with an error naming it; a port in use is an error.
//!
//! Skipped (saying so) in a build without gloo's headers, unless HANDTREE_REQUIRE_GLOO is set
//! (CI sets it: there the tests must run).

mod common;

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::{handtree, ok, stderr, wait_for_checkpoint};
use handtree_model::data_parallel::HAS_GLOO;

fn gloo() -> bool {
    if !HAS_GLOO {
        assert!(std::env::var_os("HANDTREE_REQUIRE_GLOO").is_none(), "built without gloo's headers");
        eprintln!("skipped: built without gloo's headers (scripts/setup-torch.sh fetches them)");
    }
    HAS_GLOO
}

/// The float tensors of a safetensors file, by name.
fn weights(path: &Path) -> Vec<(String, Vec<f32>)> {
    let bytes = std::fs::read(path).unwrap();
    let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut out: Vec<(String, Vec<f32>)> = file
        .tensors()
        .into_iter()
        .filter(|(_, t)| t.dtype() == safetensors::Dtype::F32)
        .map(|(name, t)| {
            let v = t.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
            (name, v)
        })
        .collect();
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

/// The largest relative difference (L2 norm of the difference over the L2 norm) of any tensor.
fn relative_difference(a: &Path, b: &Path) -> f64 {
    let (a, b) = (weights(a), weights(b));
    assert_eq!(a.len(), b.len());
    assert!(!a.is_empty());
    let norm = |v: &mut dyn Iterator<Item = f64>| v.map(|x| x * x).sum::<f64>().sqrt();
    a.iter()
        .zip(&b)
        .map(|((na, va), (nb, vb))| {
            assert_eq!(na, nb);
            let diff = norm(&mut va.iter().zip(vb).map(|(x, y)| f64::from(x - y)));
            diff / norm(&mut va.iter().map(|&x| f64::from(x))).max(1e-12)
        })
        .fold(0.0, f64::max)
}

/// The tiny preset without L_app: the appearance term reads the depth at each predicted joint's
/// pixel (its u, v rounded), a step function of the prediction, so the rounding of the
/// all-reduced gradient (1e-7 relative) moves a joint across a pixel's edge now and then and the
/// runs part from there (1.6e-3 relative by step 20 with the jitter cap, 2026-12-23). Without
/// it, the loss is smooth and the comparison measures the data parallelism alone.
fn train_args<'a>(out: &'a str, steps: &'a str) -> Vec<&'a str> {
    vec![
        "train",
        "--preset",
        "tiny",
        "--steps",
        steps,
        "--batch",
        "8",
        "--set",
        "loss.appearance=0",
        "--out",
        out,
    ]
}

#[test]
fn two_ranks_take_the_steps_of_one_process() {
    if !gloo() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (one, two) = (dir.path().join("one"), dir.path().join("two"));
    ok(&handtree(&train_args(one.to_str().unwrap(), "20")));
    let mut args = train_args(two.to_str().unwrap(), "20");
    args.extend(["--nproc", "2"]);
    let o = handtree(&args);
    ok(&o);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("2 ranks"), "{stdout}");
    let d = relative_difference(&one.join("model.safetensors"), &two.join("model.safetensors"));
    assert!(d < 1e-4, "2 ranks differ from one process by {d:e} (relative)");
    let metrics = std::fs::read_to_string(two.join("metrics.jsonl")).unwrap();
    for line in metrics.lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        assert_eq!(v["world_size"], 2, "{line}");
        assert_eq!(v["images"], v["step"].as_u64().unwrap() * 8, "the global batch counts: {line}");
    }
    // One process's log says it ran alone.
    let metrics = std::fs::read_to_string(one.join("metrics.jsonl")).unwrap();
    assert!(metrics.lines().all(|l| l.contains("\"world_size\":1")));
    // A resume on another number of ranks says which it needs.
    let o = handtree(&["train", "--out", two.to_str().unwrap(), "--resume"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--nproc 2"), "{}", stderr(&o));

    // The same job started by PyTorch's torchrun (the wheel's, where setup-torch.sh put it):
    // its agent serves the store and the ranks join it.
    let torchrun = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/torchrun");
    if !torchrun.is_file() {
        eprintln!("torchrun part skipped: {} is missing", torchrun.display());
        return;
    }
    let three = dir.path().join("three");
    let o = Command::new(&torchrun)
        .args(["--nproc-per-node", "2", "--no-python", env!("CARGO_BIN_EXE_handtree")])
        .args(train_args(three.to_str().unwrap(), "20"))
        .output()
        .unwrap();
    ok(&o);
    let d = relative_difference(&one.join("model.safetensors"), &three.join("model.safetensors"));
    assert!(d < 1e-4, "2 ranks under torchrun differ from one process by {d:e} (relative)");
}

#[test]
fn kill_minus_9_of_the_launcher_then_resume_ends_with_the_uninterrupted_weights() {
    if !gloo() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let steps = "200";
    let mut args = train_args(a.to_str().unwrap(), steps);
    args.extend(["--nproc", "2"]);
    ok(&handtree(&args));

    let mut args = train_args(b.to_str().unwrap(), steps);
    args.extend(["--nproc", "2"]);
    let mut launcher = Command::new(env!("CARGO_BIN_EXE_handtree"))
        .args(&args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_for_checkpoint(&b);
    launcher.kill().unwrap(); // SIGKILL: its ranks die with it
    launcher.wait().unwrap();
    // Nothing goes on writing: the ranks died with the launcher.
    std::thread::sleep(Duration::from_millis(500));
    assert!(!b.join("model.safetensors").exists(), "the run finished before it was killed");
    let metrics = std::fs::read_to_string(b.join("metrics.jsonl")).unwrap_or_default();
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(std::fs::read_to_string(b.join("metrics.jsonl")).unwrap_or_default(), metrics);

    let o = handtree(&["train", "--out", b.to_str().unwrap(), "--resume", "--nproc", "2"]);
    ok(&o);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(!stdout.contains(&format!("({steps} this session")), "the resumed run started over: {stdout}");
    let (wa, wb) = (
        std::fs::read(a.join("model.safetensors")).unwrap(),
        std::fs::read(b.join("model.safetensors")).unwrap(),
    );
    assert!(wa == wb, "resumed weights differ from the uninterrupted 2-rank run's");
}

/// One rank of a two-rank job started by hand (torchrun's environment), training long enough
/// to be interrupted.
fn rank(r: usize, port: u16, out: &Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_handtree"))
        .args(train_args(out.to_str().unwrap(), "100000"))
        .args(["--dist-timeout", "5"])
        .envs([
            ("MASTER_ADDR", "127.0.0.1".to_string()),
            ("MASTER_PORT", port.to_string()),
            ("WORLD_SIZE", "2".into()),
            ("RANK", r.to_string()),
            ("LOCAL_RANK", r.to_string()),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// Starts a job, waits for its first checkpoint, does `fault` to rank 1 and returns rank 0's
/// stderr, how long rank 0 took to stop after the fault, and the run folder (kept in `dir`).
fn fault(dir: &Path, signal: i32) -> (String, Duration, std::process::ExitStatus) {
    let out = dir.join("run");
    let port = free_port();
    let mut r0 = rank(0, port, &out);
    let mut r1 = rank(1, port, &out);
    wait_for_checkpoint(&out);
    // SAFETY: signalling a child of this test.
    unsafe { libc_kill(r1.id() as i32, signal) };
    let t0 = Instant::now();
    let status = r0.wait().unwrap();
    let took = t0.elapsed();
    let _ = r1.kill();
    let _ = r1.wait();
    assert!(!status.success());
    let mut err = String::new();
    std::io::Read::read_to_string(r0.stderr.as_mut().unwrap(), &mut err).unwrap();
    (err, took, status)
}

unsafe extern "C" {
    #[link_name = "kill"]
    fn libc_kill(pid: i32, sig: i32) -> i32;
}

const SIGKILL: i32 = 9;
const SIGSTOP: i32 = 19;

#[test]
fn a_rank_that_dies_or_hangs_stops_the_other_naming_it() {
    if !gloo() {
        return;
    }
    for (signal, what) in [(SIGKILL, "dies"), (SIGSTOP, "hangs")] {
        let dir = tempfile::tempdir().unwrap();
        let (err, took, status) = fault(dir.path(), signal);
        // The exit status tells a crash (a signal, no words) from an error.
        assert!(
            err.contains("rank 1 (last at step"),
            "rank 1 {what}; rank 0 ended with {status} and said: {err}"
        );
        // Within the 5 s timeout (the diagnosis waits 2 s more), not hung.
        assert!(took < Duration::from_secs(20), "rank 1 {what}: rank 0 took {took:?} to stop");
        // The checkpoint on disk is whole: the run resumes from it alone ... after saying it
        // was trained by 2 ranks.
        let run = dir.path().join("run");
        let o = handtree(&["train", "--out", run.to_str().unwrap(), "--resume"]);
        assert!(stderr(&o).contains("--nproc 2"), "{}", stderr(&o));
        assert!(
            std::fs::read_dir(&run).unwrap().all(|e| !e
                .unwrap()
                .file_name()
                .to_string_lossy()
                .contains(".tmp"))
        );
    }
}

#[test]
fn a_port_in_use_is_an_error_naming_it() {
    if !gloo() {
        return;
    }
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port().to_string();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let mut args = train_args(out.to_str().unwrap(), "20");
    args.extend(["--nproc", "2", "--dist-timeout", "5"]);
    let t0 = Instant::now();
    let o =
        Command::new(env!("CARGO_BIN_EXE_handtree")).args(&args).env("MASTER_PORT", &port).output().unwrap();
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(err.contains(&format!("port {port}")) && err.contains("in use"), "{err}");
    assert!(t0.elapsed() < Duration::from_secs(30), "took {:?}", t0.elapsed());
    assert!(!out.exists(), "a run that never started left a folder");
}
