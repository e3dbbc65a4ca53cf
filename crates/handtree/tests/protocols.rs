//! The field's protocols end to end on fixtures in each dataset's exact layout (`handtree synth
//! --layout`): train on the dataset's folders, `test` writes the field's result file, `eval`
//! scores it beside a published method, `crossval` runs MSRA's folds; and bad input in each
//! layout is an error naming the file (and line), exit 2, with no run folder or result left.

mod common;

use std::path::{Path, PathBuf};

use common::{handtree, ok, refused};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn data_nyu() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/nyu")
}

/// `handtree synth --layout <layout>` into `dir` with `extra` arguments.
fn fixture(layout: &str, dir: &Path, extra: &[&str]) {
    let mut args = vec!["synth", "--layout", layout, "--out", s(dir)];
    args.extend_from_slice(extra);
    ok(&handtree(&args));
}

/// `handtree train --dataset <dataset> --root <root> --preset tiny --steps <steps>` + `extra`.
fn train(dataset: &str, root: &Path, run: &Path, steps: &str, extra: &[&str]) -> std::process::Output {
    let mut args =
        vec!["train", "--dataset", dataset, "--root", s(root), "--preset", "tiny", "--steps", steps];
    args.extend_from_slice(&["--out", s(run)]);
    args.extend_from_slice(extra);
    handtree(&args)
}

fn lines_of(path: &Path) -> Vec<Vec<f64>> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect())
        .collect()
}

/// The issue's example: NYU fixture, train on its 36 joints, test on a folder holding only the
/// real NYU frame with REN's centres, eval beside A2J's line for that frame.
#[test]
fn nyu_fixture_trains_and_the_real_frame_is_scored_beside_a2j() {
    let dir = tempfile::tempdir().unwrap();
    let (d, run) = (dir.path().join("nyu"), dir.path().join("run"));
    fixture("nyu", &d, &["--count", "200", "--test", "20"]);
    // Three kinects, 36 joints.
    assert!(d.join("train/depth_3_0000200.png").is_file() && d.join("test/depth_2_0000020.png").is_file());
    let o = train("nyu", &d, &run, "30", &[]);
    ok(&o);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("of 600 kept by the redundancy removal"), "{out}");
    let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(config.contains("joints = \"nyu36\""), "{config}");
    // The fixture's own test split, depth-only centres, scored against the ground-truth file
    // the fixture carries in the field's format.
    let fx = dir.path().join("fx.txt");
    ok(&handtree(&["test", "--model", s(&run), "--dataset", "nyu", "--root", s(&d), "--out", s(&fx)]));
    assert_eq!(lines_of(&fx).len(), 20);
    let gt = d.join("nyu_test_groundtruth_label.txt");
    ok(&handtree(&[
        "eval",
        "--dataset",
        "nyu",
        "--gt",
        s(&gt),
        "--pred",
        s(&fx),
        "--out",
        s(&dir.path().join("e")),
    ]));

    let q = dir.path().join("q");
    std::fs::create_dir_all(q.join("test")).unwrap();
    std::fs::copy(data_nyu().join("samples/depth_1_0000001.png"), q.join("test/depth_1_0000001.png"))
        .unwrap();
    let ours = dir.path().join("ours.txt");
    let ren = data_nyu().join("centers/ren_center_uvd.txt");
    let o = handtree(&[
        "test",
        "--model",
        s(&run),
        "--dataset",
        "nyu",
        "--root",
        s(&q),
        "--centres",
        s(&ren),
        "--out",
        s(&ours),
    ]);
    ok(&o);
    let lines = lines_of(&ours);
    assert_eq!(lines.len(), 1);
    assert_eq!(lines[0].len(), 42, "NYU's 14 joints");
    // The frame's ground truth and A2J's prediction: line 1 of the shipped files.
    let g = common::first_line_of(&data_nyu().join("nyu_test_groundtruth_label.txt"), dir.path(), "g.txt");
    let a2j = common::first_line_of(&data_nyu().join("results/ICCV19_NYU_A2J.txt"), dir.path(), "a2j.txt");
    let report = dir.path().join("report");
    let o = handtree(&[
        "eval",
        "--dataset",
        "nyu",
        "--gt",
        s(&g),
        "--pred",
        &format!("ours={}", ours.display()),
        "--pred",
        &format!("A2J={}", a2j.display()),
        "--out",
        s(&report),
    ]);
    ok(&o);
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(table.contains("ours") && table.contains("A2J"), "{table}");

    // A run that predicts the canonical hand cannot write NYU's 14 joints: refused, no file.
    let canon = dir.path().join("canon");
    ok(&handtree(&["train", "--preset", "tiny", "--steps", "2", "--out", s(&canon)]));
    let none = dir.path().join("none.txt");
    let o = handtree(&["test", "--model", s(&canon), "--dataset", "nyu", "--root", s(&q), "--out", s(&none)]);
    refused(&o, &["canonical21", "nyu14"]);
    assert!(!none.exists());
}

#[test]
fn icvl_fixture_trains_and_tests_in_the_fields_order() {
    let dir = tempfile::tempdir().unwrap();
    let (d, run) = (dir.path().join("icvl"), dir.path().join("run"));
    fixture("icvl", &d, &["--count", "80", "--test", "21"]);
    ok(&train("icvl", &d, &run, "20", &[]));
    let out = dir.path().join("icvl.txt");
    ok(&handtree(&["test", "--model", s(&run), "--dataset", "icvl", "--root", s(&d), "--out", s(&out)]));
    let lines = lines_of(&out);
    assert_eq!(lines.len(), 21, "test_seq_1 then test_seq_2");
    assert!(lines.iter().all(|l| l.len() == 48), "ICVL's 16 joints");
}

#[test]
fn hands2017_fixture_trains_tests_and_evaluates() {
    let dir = tempfile::tempdir().unwrap();
    let (d, run) = (dir.path().join("hands2017"), dir.path().join("run"));
    fixture("hands2017", &d, &["--count", "60", "--test", "9"]);
    ok(&train("hands2017", &d, &run, "20", &[]));
    let out = dir.path().join("hands2017.txt");
    ok(&handtree(&["test", "--model", s(&run), "--dataset", "hands2017", "--root", s(&d), "--out", s(&out)]));
    let lines = lines_of(&out);
    assert_eq!(lines.len(), 9, "the frames frame/BoundingBox.txt lists");
    assert!(lines.iter().all(|l| l.len() == 63), "21 joints");
    let gt = d.join("hands2017_test_groundtruth_label.txt");
    let o = handtree(&[
        "eval",
        "--dataset",
        "hands2017",
        "--gt",
        s(&gt),
        "--pred",
        s(&out),
        "--out",
        s(&dir.path().join("eval")),
    ]);
    ok(&o);
    let out_text = String::from_utf8_lossy(&o.stdout);
    assert!(out_text.contains("hands2017 (21 joints"), "{out_text}");
    // Without the test labels, the training file's tail is the labelled test split.
    std::fs::remove_file(d.join("frame/Test_Annotation.txt")).unwrap();
    let run2 = dir.path().join("run2");
    let o = train("hands2017", &d, &run2, "5", &[]);
    ok(&o);
    // A line with the wrong count names the file and the line.
    let labels = d.join("training/Training_Annotation.txt");
    let text = std::fs::read_to_string(&labels).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    lines[4] = lines[4].rsplit_once('\t').unwrap().0.to_string();
    std::fs::write(&labels, lines.join("\n")).unwrap();
    let run3 = dir.path().join("run3");
    refused(
        &train("hands2017", &d, &run3, "5", &[]),
        &["Training_Annotation.txt:5:", "expected 63 values, found 62"],
    );
    assert!(!run3.exists());
}

/// One synthetic run in the union of the datasets' joints writes every dataset's result files.
#[test]
fn a_union_run_writes_every_datasets_result_files() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    ok(&handtree(&["train", "--preset", "tiny", "--joints", "union24", "--steps", "10", "--out", s(&run)]));
    for (layout, extra, joints) in [
        ("nyu", &["--count", "1", "--test", "3"][..], 14),
        ("icvl", &["--count", "1", "--test", "3"][..], 16),
        ("msra", &["--subjects", "2", "--count", "4"][..], 21),
        ("hands2017", &["--count", "1", "--test", "3"][..], 21),
    ] {
        let d = dir.path().join(layout);
        fixture(layout, &d, extra);
        let out = dir.path().join(format!("{layout}.txt"));
        let mut args =
            vec!["test", "--model", s(&run), "--dataset", layout, "--root", s(&d), "--out", s(&out)];
        if layout == "msra" {
            args.extend_from_slice(&["--test-subject", "1"]);
        }
        ok(&handtree(&args));
        let lines = lines_of(&out);
        assert!(
            !lines.is_empty() && lines.iter().all(|l| l.len() == 3 * joints),
            "{layout}: {joints} joints"
        );
    }
}

#[test]
fn msra_crossval_writes_every_fold_and_the_mean() {
    let dir = tempfile::tempdir().unwrap();
    let (m, cv) = (dir.path().join("m"), dir.path().join("cv"));
    fixture("msra", &m, &["--subjects", "3", "--count", "60"]);
    let crossval = || {
        let args = ["crossval", "--dataset", "msra", "--root", s(&m), "--preset", "tiny", "--steps", "20"];
        handtree(&[&args[..], &["--out", s(&cv)]].concat())
    };
    let o = crossval();
    ok(&o);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(cv.join("crossval.json")).unwrap()).unwrap();
    let folds = json["folds"].as_array().unwrap();
    assert_eq!(folds.len(), 3);
    let frames: u64 = folds.iter().map(|f| f["frames"].as_u64().unwrap()).sum();
    assert_eq!(frames, 60);
    // The mean over all frames is the frame-weighted mean of the folds'.
    let weighted: f64 = folds
        .iter()
        .map(|f| f["mean_error_mm"].as_f64().unwrap() * f["frames"].as_f64().unwrap())
        .sum::<f64>()
        / frames as f64;
    let mean = json["mean_error_mm"].as_f64().unwrap();
    assert!(mean.is_finite() && (mean - weighted).abs() < 1e-6, "{mean} vs {weighted}");
    assert!(cv.join("report/success_max.png").is_file());
    for k in 0..3 {
        let lines = lines_of(&cv.join(format!("P{k}/result_uvd.txt")));
        assert_eq!(lines.len(), 20);
        assert!(lines.iter().all(|l| l.len() == 63));
    }
    // A rerun keeps the finished folds.
    let o = crossval();
    ok(&o);
    assert_eq!(String::from_utf8_lossy(&o.stdout).matches("trained earlier, kept").count(), 3);
    // test on one subject writes that subject's frames.
    let out = dir.path().join("p1.txt");
    let run = cv.join("P1");
    ok(&handtree(&[
        "test",
        "--model",
        s(&run),
        "--dataset",
        "msra",
        "--root",
        s(&m),
        "--test-subject",
        "1",
        "--out",
        s(&out),
    ]));
    assert_eq!(lines_of(&out).len(), 20);
}

/// Each malformed layout: exit 2, the file (and line) named, no run folder.
#[test]
fn bad_dataset_folders_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let copy = |from: &Path, to: &Path| {
        let o = std::process::Command::new("cp").args(["-r", s(from), s(to)]).output().unwrap();
        assert!(o.status.success());
    };

    let nyu = dir.path().join("nyu");
    fixture("nyu", &nyu, &["--count", "8", "--test", "4"]);
    let no_mat = dir.path().join("no_mat");
    copy(&nyu, &no_mat);
    std::fs::remove_file(no_mat.join("train/joint_data.mat")).unwrap();
    refused(&train("nyu", &no_mat, &run, "5", &[]), &["train/joint_data.mat"]);
    assert!(!run.exists());
    let no_kinect = dir.path().join("no_kinect");
    copy(&nyu, &no_kinect);
    std::fs::remove_file(no_kinect.join("train/depth_2_0000003.png")).unwrap();
    refused(&train("nyu", &no_kinect, &run, "5", &[]), &["depth_2_0000003.png", "missing"]);
    assert!(!run.exists());

    let icvl = dir.path().join("icvl");
    fixture("icvl", &icvl, &["--count", "8", "--test", "4"]);
    let labels = icvl.join("Training/labels.txt");
    let text = std::fs::read_to_string(&labels).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    lines[2] = lines[2].rsplit_once(' ').unwrap().0.to_string(); // one value short
    std::fs::write(&labels, lines.join("\n") + "\n").unwrap();
    refused(&train("icvl", &icvl, &run, "5", &[]), &["labels.txt:3:"]);
    assert!(!run.exists());

    let msra = dir.path().join("msra");
    fixture("msra", &msra, &["--subjects", "3", "--count", "18"]);
    refused(&train("msra", &msra, &run, "5", &["--test-subject", "9"]), &["test subject 9 out of range"]);
    refused(&train("msra", &msra, &run, "5", &[]), &["leave-one-subject-out"]);
    assert!(!run.exists());
    let empty = dir.path().join("msra_empty");
    copy(&msra, &empty);
    std::fs::create_dir_all(empty.join("P5")).unwrap();
    refused(&train("msra", &empty, &run, "5", &["--test-subject", "0"]), &["P5", "no frames"]);
    assert!(!run.exists());
    let cv = dir.path().join("cv");
    let o = handtree(&[
        "crossval",
        "--dataset",
        "msra",
        "--root",
        s(&empty),
        "--preset",
        "tiny",
        "--out",
        s(&cv),
    ]);
    refused(&o, &["P5", "no frames"]);
    assert!(!cv.exists());
    // A frame whose box lies outside its 320x240 image: found when training reads it.
    let bad_box = dir.path().join("msra_box");
    copy(&msra, &bad_box);
    let bin = bad_box.join("P1/1/000000_depth.bin");
    let mut bytes = std::fs::read(&bin).unwrap();
    bytes[16..20].copy_from_slice(&400i32.to_le_bytes()); // right edge beyond the width
    std::fs::write(&bin, &bytes).unwrap();
    refused(&train("msra", &bad_box, &run, "5", &["--test-subject", "0"]), &["000000_depth.bin", "outside"]);
    assert!(!run.exists(), "a failed new run leaves no folder");
    let out = dir.path().join("r.txt");
    let o = handtree(&["crossval", "--dataset", "nyu", "--root", s(&nyu), "--out", s(&out)]);
    refused(&o, &["--dataset msra"]);
    assert!(!out.exists());
}
