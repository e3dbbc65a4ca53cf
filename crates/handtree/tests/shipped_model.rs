//! The model shipped in `models/handtree-synth-v1` serves every verb with no `--model` and no
//! training: `predict` on the real NYU frame, `test` on a folder holding it followed by `eval`
//! beside A2J's line (NYU's 14 joints), `live`, and `eval` of its held-out set; said once on
//! stderr. A copy with a file missing or changed is refused naming the file, and says how to
//! get the model back.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use common::{free_port, handtree, ok, stderr};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

const SAID: &str = "no --model given: using the shipped model";

fn said_once(o: &Output) {
    assert_eq!(stderr(o).matches(SAID).count(), 1, "{}", stderr(o));
}

#[test]
fn the_shipped_model_serves_every_verb() {
    let dir = tempfile::tempdir().unwrap();
    let frame = repo().join("data/nyu/samples/depth_1_0000001.png");
    let out = dir.path().join("predict");
    let o = handtree(&["predict", "--input", s(&frame), "--dataset", "nyu", "--out", s(&out)]);
    ok(&o);
    said_once(&o);
    let pred = std::fs::read_to_string(out.join("predictions_uvd.txt")).unwrap();
    assert_eq!(pred.split_whitespace().count(), 42, "NYU's 14 joints: {pred}");

    let root = dir.path().join("nyu");
    std::fs::create_dir_all(root.join("test")).unwrap();
    std::fs::copy(&frame, root.join("test/depth_1_0000001.png")).unwrap();
    let ours = dir.path().join("ours.txt");
    let o = handtree(&["test", "--dataset", "nyu", "--root", s(&root), "--out", s(&ours)]);
    ok(&o);
    said_once(&o);
    let gt =
        common::first_line_of(&repo().join("data/nyu/nyu_test_groundtruth_label.txt"), dir.path(), "gt.txt");
    let a2j =
        common::first_line_of(&repo().join("data/nyu/results/ICCV19_NYU_A2J.txt"), dir.path(), "a2j.txt");
    let o = handtree(&[
        "eval",
        "--dataset",
        "nyu",
        "--gt",
        s(&gt),
        "--pred",
        &format!("shipped={}", ours.display()),
        "--pred",
        &format!("A2J={}", a2j.display()),
        "--out",
        s(&dir.path().join("eval")),
    ]);
    ok(&o);
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(
        table.contains("nyu (14 joints") && table.contains("shipped") && table.contains("A2J"),
        "{table}"
    );

    // live, on a short synthetic sequence.
    let seq = dir.path().join("seq");
    ok(&handtree(&["synth", "--sequence", "--count", "0", "--test", "10", "--seed", "5", "--out", s(&seq)]));
    let port = free_port().to_string();
    let o = handtree(&["live", "--source", s(&seq.join("test")), "--fps", "0", "--port", &port]);
    ok(&o);
    said_once(&o);
    // live runs the folder's int8 graph: it finds and poses the hand as fp32 would (a graph
    // quantised wrongly once put the pose 104 mm off and lost the hand in most frames).
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("10 of 10 labelled frames"), "{text}");
    let error: f64 = text
        .split("mean 3D error against the source's labels: ")
        .nth(1)
        .and_then(|t| t.split(" mm").next())
        .and_then(|t| t.trim().parse().ok())
        .unwrap_or_else(|| panic!("no mean error in {text}"));
    assert!(error < 30.0, "live's mean error {error} mm on a hand alone");

    // eval of the held-out set writes its report outside the shipped folder.
    let report = dir.path().join("report");
    let o = handtree(&["eval", "--frames", "8", "--out", s(&report)]);
    ok(&o);
    said_once(&o);
    assert!(report.join("evaluation.json").is_file());
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        if e.path().is_dir() {
            copy_dir(&e.path(), &to.join(e.file_name()));
        } else {
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }
}

/// Runs the binary in `cwd` (where `models/` is looked for first).
fn handtree_in(cwd: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_handtree")).current_dir(cwd).args(args).output().unwrap()
}

#[test]
fn a_damaged_shipped_model_is_refused_by_file() {
    let dir = tempfile::tempdir().unwrap();
    let copy = dir.path().join("models/handtree-synth-v1");
    copy_dir(&repo().join("models/handtree-synth-v1"), &copy);
    let frame = repo().join("data/nyu/samples/depth_1_0000001.png");
    let args = ["predict", "--input", s(&frame), "--dataset", "nyu", "--out", "predicted"];
    ok(&handtree_in(dir.path(), &args));

    let weights = copy.join("model.safetensors");
    let mut bytes = std::fs::read(&weights).unwrap();
    let k = bytes.len() - 100;
    bytes[k] ^= 0x40;
    std::fs::write(&weights, &bytes).unwrap();
    std::fs::remove_dir_all(dir.path().join("predicted")).unwrap();
    let o = handtree_in(dir.path(), &args);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.contains("model.safetensors: corrupt") && err.contains("git checkout"), "{err}");
    assert!(!dir.path().join("predicted").exists(), "nothing written");

    std::fs::remove_file(copy.join("centre.json")).unwrap();
    let o = handtree_in(dir.path(), &["test", "--dataset", "nyu", "--root", "x", "--out", "x.txt"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.contains("centre.json: missing") && err.contains("train-shipped-model.sh"), "{err}");
}
