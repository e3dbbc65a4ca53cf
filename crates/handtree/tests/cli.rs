//! The `handtree` binary end to end: outputs, exit codes and messages on bad input.

mod common;

use std::path::{Path, PathBuf};

use common::{handtree, refused, stderr};

fn data_nyu() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/nyu")
}

fn gt() -> PathBuf {
    data_nyu().join("nyu_test_groundtruth_label.txt")
}

/// The ground truth with line `line` (1-based) replaced by `f(line)`, or removed if `None`.
fn corrupt_gt(dir: &Path, name: &str, line: usize, f: impl Fn(&str) -> Option<String>) -> PathBuf {
    let text = std::fs::read_to_string(gt()).unwrap();
    let mut out = String::new();
    for (i, l) in text.lines().enumerate() {
        let new = if i + 1 == line { f(l) } else { Some(l.to_string()) };
        if let Some(new) = new {
            out.push_str(&new);
            out.push('\n');
        }
    }
    let path = dir.join(name);
    std::fs::write(&path, out).unwrap();
    path
}

/// Runs eval with one prediction file and expects exit code 2, a message containing every
/// `needle`, and no output folder.
fn expect_rejected(pred: &Path, needles: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("report");
    let o = handtree(&[
        "eval",
        "--dataset",
        "nyu",
        "--gt",
        gt().to_str().unwrap(),
        "--pred",
        pred.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    refused(&o, needles);
    assert!(!out.exists(), "partial output left behind");
}

#[test]
fn eval_writes_table_json_and_figures() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("report");
    let dpp = data_nyu().join("results/ICCVW17_NYU_DeepPrior++.txt");
    let pose_ren = data_nyu().join("results/NEUCOM18_NYU_Pose_REN.txt");
    let o = handtree(&[
        "eval",
        "--dataset",
        "nyu",
        "--gt",
        gt().to_str().unwrap(),
        "--pred",
        &format!("DPP={}", dpp.display()),
        "--pred",
        pose_ren.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(table.contains("DPP") && table.contains("12.238") && table.contains("44.7%"), "{table}");
    assert!(table.contains("Pose-REN") && table.contains("11.811"), "{table}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("evaluation.json")).unwrap()).unwrap();
    let methods = json["methods"].as_array().unwrap();
    assert_eq!(methods[0]["name"], "DPP");
    assert_eq!(methods[0]["success_max"].as_array().unwrap().len(), 81);
    assert_eq!(methods[0]["per_joint_mean_mm"].as_array().unwrap().len(), 14);
    for png in ["success_max.png", "success_mean.png", "per_joint.png"] {
        let bytes = std::fs::read(out.join(png)).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{png}");
    }
}

#[test]
fn eval_defaults_to_the_shipped_results() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("report");
    let o = handtree(&["eval", "--dataset", "nyu", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let table = String::from_utf8_lossy(&o.stdout);
    assert_eq!(table.lines().filter(|l| l.ends_with('%')).count(), 12, "{table}");
    assert!(table.contains("V2V-PoseNet") && table.contains("8.419"), "{table}");
    // A given method beside the shipped ones: 13 rows.
    let a2j = data_nyu().join("results/ICCV19_NYU_A2J.txt");
    let o = handtree(&[
        "eval",
        "--dataset",
        "nyu",
        "--pred",
        &format!("Ours={}", a2j.display()),
        "--with-published",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let table = String::from_utf8_lossy(&o.stdout);
    assert_eq!(table.lines().filter(|l| l.ends_with('%')).count(), 13, "{table}");
    assert!(table.lines().any(|l| l.starts_with("Ours") && l.contains("8.610")), "{table}");
}

/// `line` with its value number `k` (0-based) replaced by `new`.
fn replace_value(line: &str, k: usize, new: &str) -> String {
    let mut v: Vec<&str> = line.split_whitespace().collect();
    v[k] = new;
    v.join(" ")
}

#[test]
fn wrong_value_count_names_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let p = corrupt_gt(dir.path(), "short.txt", 17, |l| {
        let v: Vec<&str> = l.split_whitespace().collect();
        Some(v[..41].join(" "))
    });
    expect_rejected(&p, &["short.txt:17:", "expected 42 values (14 joints x 3), found 41"]);
}

#[test]
fn non_number_names_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let p = corrupt_gt(dir.path(), "word.txt", 5, |l| Some(replace_value(l, 1, "abc")));
    expect_rejected(&p, &["word.txt:5:", "value 2 \"abc\" is not a number"]);
}

#[test]
fn nan_and_inf_are_rejected() {
    let dir = tempfile::tempdir().unwrap();
    for (name, bad) in [("nan.txt", "nan"), ("inf.txt", "inf"), ("neg_inf.txt", "-inf")] {
        let p = corrupt_gt(dir.path(), name, 3, |l| Some(replace_value(l, 4, bad)));
        expect_rejected(&p, &[&format!("{name}:3:"), "value 5 is", "must be finite"]);
    }
}

#[test]
fn frame_count_mismatch_is_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let p = corrupt_gt(dir.path(), "fewer.txt", 100, |_| None);
    expect_rejected(&p, &["fewer.txt: 8251 frames", "has 8252"]);
}

#[test]
fn empty_and_missing_files_are_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("empty.txt");
    std::fs::write(&empty, "").unwrap();
    expect_rejected(&empty, &["empty.txt: the file is empty"]);
    let missing = dir.path().join("missing.txt");
    expect_rejected(&missing, &["missing.txt: cannot read"]);
}

#[test]
fn unknown_dataset_is_rejected() {
    let o = handtree(&["eval", "--dataset", "hands2016", "--gt", "x", "--pred", "y"]);
    refused(&o, &["unknown dataset \"hands2016\"", "hands2017"]);
}

#[test]
fn crop_draws_the_real_nyu_frame() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("crop.png");
    let frame = data_nyu().join("samples/depth_1_0000001.png");
    let o = handtree(&[
        "crop",
        "--dataset",
        "nyu",
        "--frame",
        frame.to_str().unwrap(),
        "--label",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("14 of 14 joints inside the crop"));
    let bytes = std::fs::read(&out).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    // With REN's centres file instead of the estimate.
    let centres = data_nyu().join("centers/ren_center_uvd.txt");
    let o = handtree(&[
        "crop",
        "--dataset",
        "nyu",
        "--frame",
        frame.to_str().unwrap(),
        "--label",
        "1",
        "--centres",
        centres.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("centre: x -141.8 y -38.1 z 756.4 mm"));
}

#[test]
fn crop_rejects_a_frame_of_the_wrong_kind() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("crop.png");
    // An NYU RGB PNG read as an ICVL 16-bit frame.
    let frame = data_nyu().join("samples/depth_1_0000001.png");
    let o = handtree(&[
        "crop",
        "--dataset",
        "icvl",
        "--frame",
        frame.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    refused(&o, &["depth_1_0000001.png: expected a 16-bit grey"]);
    // A 128x128 preprocessed crop (8-bit values in RGB) holds no depth readings in range.
    let crop = data_nyu().join("samples/crop128_0.png");
    let o = handtree(&[
        "crop",
        "--dataset",
        "nyu",
        "--frame",
        crop.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    refused(&o, &["crop128_0.png: cannot estimate the hand centre: no hand found"]);
    let o = handtree(&[
        "crop",
        "--dataset",
        "msra",
        "--frame",
        frame.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    refused(&o, &["depth_1_0000001.png: image size"]);
    assert!(!out.exists());
}

#[test]
fn synth_writes_both_splits_in_nyu_format() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("synth");
    let o =
        handtree(&["synth", "--count", "12", "--test", "4", "--seed", "9", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("train: 12 frames") && stdout.contains("self-occluded"), "{stdout}");
    for split in ["train", "test"] {
        assert!(out.join(split).join("joint_data.mat").is_file());
        assert!(out.join(split).join("depth_1_0000004.png").is_file());
    }
    assert!(out.join("contact_sheet.png").is_file() && out.join("synth.json").is_file());
    // The test labels are in the field's format: the ground truth scores 0 against itself.
    let labels = out.join("test/labels_uvd.txt");
    let o = handtree(&[
        "eval",
        "--dataset",
        "synth",
        "--gt",
        labels.to_str().unwrap(),
        "--pred",
        labels.to_str().unwrap(),
        "--out",
        dir.path().join("eval").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("0.000"));
    let o = handtree(&["synth", "--count", "0", "--test", "0", "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn dedup_counts_the_remaining_frames_and_writes_them() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("kept.txt");
    let o = handtree(&[
        "dedup",
        "--labels",
        gt().to_str().unwrap(),
        "--dataset",
        "nyu",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    let kept: Vec<usize> =
        std::fs::read_to_string(&out).unwrap().lines().map(|l| l.parse().unwrap()).collect();
    assert!(stdout.starts_with(&format!("{} of 8252 frames remain", kept.len())), "{stdout}");
    assert_eq!(kept[0], 1);
    assert!(kept.windows(2).all(|w| w[0] < w[1]) && kept.len() < 8252);
    // A larger threshold keeps fewer frames.
    let o = handtree(&["dedup", "--labels", gt().to_str().unwrap(), "--threshold", "30"]);
    let fewer: usize = String::from_utf8_lossy(&o.stdout).split_whitespace().next().unwrap().parse().unwrap();
    assert!(fewer < kept.len());
    let o = handtree(&["dedup", "--labels", "/nonexistent/labels.txt"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("/nonexistent/labels.txt"));
}

#[test]
fn augment_draws_a_grid() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("grid.png");
    let o = handtree(&["augment", "--count", "2", "--per", "3", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let bytes = std::fs::read(&out).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
}

/// The realistic scenes and each sensor model through `handtree synth`; bad scene and sensor
/// settings are refused naming the setting, exit 2, with nothing written.
#[test]
fn synth_writes_scenes_and_sensor_models_and_refuses_bad_settings() {
    let dir = tempfile::tempdir().unwrap();
    // Writes two training frames and one test frame with `settings`, returns synth.json.
    let synth = |name: &str, settings: &[&str]| {
        let out = dir.path().join(name);
        let mut args = vec!["synth", "--count", "2", "--test", "1", "--out", out.to_str().unwrap()];
        args.extend_from_slice(settings);
        let o = handtree(&args);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        assert!(out.join("test/labels_uvd.txt").is_file());
        let json = std::fs::read_to_string(out.join("synth.json")).unwrap();
        serde_json::from_str::<serde_json::Value>(&json).unwrap()
    };
    for sensor in ["kinect_v1", "time_of_flight", "coded_light", "active_stereo"] {
        let json = synth(sensor, &["--scene", "realistic", "--sensor", sensor]);
        assert_eq!(json["config"]["sensor_models"][0], sensor);
    }
    // The smooth hand surface, recorded with the frames' distribution.
    let json = synth("blended", &["--set", "surface={kind=\"blended\", radius_mm=8.0}"]);
    assert_eq!(json["config"]["surface"]["kind"], "blended");
    assert_eq!(json["config"]["surface"]["radius_mm"], 8.0);
    let bad = dir.path().join("bad");
    let o = handtree(&["synth", "--sensor", "lidar", "--out", bad.to_str().unwrap()]);
    refused(&o, &["unknown sensor model \"lidar\""]);
    let o = handtree(&[
        "train",
        "--preset",
        "tiny",
        "--scene",
        "realistic",
        "--set",
        "data.synth.scene.body=1.5",
        "--out",
        bad.to_str().unwrap(),
    ]);
    refused(&o, &["scene.body must be a probability"]);
    let o = handtree(&[
        "train",
        "--preset",
        "tiny",
        "--scene",
        "realistic",
        "--set",
        "data.synth.view.egocentric=2",
        "--out",
        bad.to_str().unwrap(),
    ]);
    refused(&o, &["view.egocentric"]);
    let o =
        handtree(&["synth", "--scene", "realistic", "--set", "scene.body=3", "--out", bad.to_str().unwrap()]);
    refused(&o, &["scene.body must be a probability in [0, 1], got 3"]);
    let o = handtree(&[
        "synth",
        "--set",
        "surface={kind=\"blended\", radius_mm=40.0}",
        "--out",
        bad.to_str().unwrap(),
    ]);
    refused(&o, &["surface.radius_mm must be within 0.5-30 mm, got 40"]);
    let o = handtree(&[
        "train",
        "--preset",
        "tiny",
        "--set",
        "data.synth.shape.wrist_deg={flexion=120.0, extension=70.0, radial=20.0, ulnar=30.0}",
        "--out",
        bad.to_str().unwrap(),
    ]);
    refused(&o, &["shape.wrist_deg.flexion must lie within 0-90 degrees, got 120"]);
    let o = handtree(&["synth", "--set", "scene.bdy=1", "--out", bad.to_str().unwrap()]);
    refused(&o, &["--set scene.bdy=1"]);
    // A layout's camera is the dataset's: a camera setting would be ignored, so it is refused.
    for set in ["camera.fx=383.0", "width=320"] {
        let o = handtree(&["synth", "--test", "2", "--set", set, "--out", bad.to_str().unwrap()]);
        refused(&o, &[&format!("--set {set}"), "--sensor NAME --camera-files"]);
    }
    assert!(!bad.exists(), "nothing is written on bad input");
}
