//! A depth camera's own files, without `--dataset`: 16-bit PNGs in 1/8 mm units with a camera
//! file (as `handtree synth --sensor coded_light --camera-files` writes them, the SR300 class)
//! run through `predict --camera` and `live --camera`; a camera file of another size is
//! refused naming both files, exit 2, nothing written.

mod common;

use std::path::Path;

use common::{free_port, handtree, ok, small_camera, stderr};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn a_cameras_16_bit_frames_run_through_predict_and_live() {
    let dir = tempfile::tempdir().unwrap();
    let (frames, run) = (dir.path().join("sr300"), dir.path().join("run"));
    let o = handtree(&[
        "synth",
        "--sensor",
        "coded_light",
        "--camera-files",
        "--count",
        "0",
        "--test",
        "8",
        "--seed",
        "9",
        "--out",
        s(&frames),
    ]);
    ok(&o);
    let camera = frames.join("camera.toml");
    let text = std::fs::read_to_string(&camera).unwrap();
    assert!(text.contains("depth_scale_mm = 0.125") && text.contains("fx = 475.065948"), "{text}");
    ok(&handtree(&["train", "--preset", "tiny", "--steps", "10", "--out", s(&run)]));

    // predict: every frame, in the run's own joints.
    let test = frames.join("test");
    let inputs: Vec<String> =
        (0..8).map(|i| test.join(format!("depth_{i:06}.png")).display().to_string()).collect();
    let out = dir.path().join("pred");
    let mut args = vec!["predict", "--model", s(&run), "--camera", s(&camera), "--out", s(&out), "--input"];
    args.extend(inputs.iter().map(String::as_str));
    let o = handtree(&args);
    ok(&o);
    let lines = std::fs::read_to_string(out.join("predictions_uvd.txt")).unwrap();
    assert_eq!(lines.lines().count(), 8);
    assert!(lines.lines().all(|l| l.split_whitespace().count() == 63), "canonical21");
    // eval scores them in the camera's mm (`--camera`), against the labels in its uvd.
    let scored = |extra: &[&str]| {
        let preds = out.join("predictions_uvd.txt");
        let (labels, to) = (test.join("labels_uvd.txt"), dir.path().join("eval"));
        let mut args = vec!["eval", "--dataset", "synth", "--gt", s(&labels), "--pred"];
        args.extend([s(&preds), "--out", s(&to)]);
        args.extend_from_slice(extra);
        handtree(&args)
    };
    let mean_of = |o: &std::process::Output| -> f64 {
        let text = String::from_utf8_lossy(&o.stdout).to_string();
        let row =
            text.lines().find(|l| l.starts_with("predictions_uvd ")).unwrap_or_else(|| panic!("{text}"));
        row.split_whitespace().nth(1).unwrap().parse().unwrap()
    };
    let (theirs, nyus) = (scored(&["--camera", s(&camera)]), scored(&[]));
    ok(&theirs);
    assert!(String::from_utf8_lossy(&theirs.stdout).contains("uvd in "), "the camera is named");
    // The mean 3D distance in the camera's mm, computed here from the two files.
    let sr300 =
        handtree_core::CameraIntrinsics { fx: 475.065948, fy: -475.065857, cx: 315.944855, cy: 245.287079 };
    let xyz = |path: &Path| -> Vec<[f64; 3]> {
        let v: Vec<f64> =
            std::fs::read_to_string(path).unwrap().split_whitespace().map(|t| t.parse().unwrap()).collect();
        v.chunks_exact(3).map(|p| sr300.uvd_to_xyz([p[0], p[1], p[2]])).collect()
    };
    let (p, g) = (xyz(&out.join("predictions_uvd.txt")), xyz(&test.join("labels_uvd.txt")));
    let want =
        p.iter().zip(&g).map(|(a, b)| (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt()).sum::<f64>()
            / p.len() as f64;
    let (theirs, nyus) = (mean_of(&theirs), mean_of(&nyus));
    assert!((theirs - want).abs() < 2e-3, "scored {theirs} mm, the files' distance {want}");
    assert!((nyus - want).abs() > 0.01, "NYU's camera gave the camera's mm: {nyus}");
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "fx = 'wide'\n").unwrap();
    common::refused(&scored(&["--camera", s(&bad)]), &["bad.toml"]);
    // The same camera written as its intrinsics usually are, y down (positive fy): the same
    // predictions (the networks work y up; uvd does not depend on it). Before, y flipped.
    let y_down = dir.path().join("y_down.toml");
    std::fs::write(&y_down, text.replace("fy = -475.065857", "fy = 475.065857")).unwrap();
    let out2 = dir.path().join("pred_y_down");
    let mut args = vec!["predict", "--model", s(&run), "--camera", s(&y_down), "--out", s(&out2), "--input"];
    args.extend(inputs.iter().map(String::as_str));
    ok(&handtree(&args));
    assert_eq!(
        std::fs::read_to_string(out2.join("predictions_uvd.txt")).unwrap(),
        lines,
        "fy's sign changed the predictions"
    );

    // A left hand: the frames mirrored left to right, predicted with --hand left, give the
    // right-hand predictions mirrored (exactly, with the principal point at the image's middle
    // column, where the mirrored camera is the camera itself).
    let centred = dir.path().join("centred.toml");
    std::fs::write(&centred, text.replace("cx = 315.944855", "cx = 319.5")).unwrap();
    let mirrored_dir = dir.path().join("mirrored");
    std::fs::create_dir(&mirrored_dir).unwrap();
    // A frame in mm, from a 16-bit PNG in the SR300's 1/8 mm.
    let read_mm = |p: &Path| {
        let raw = handtree_data::read_depth_png(p, handtree_data::DepthPng::Gray16).unwrap();
        handtree_core::DepthImage::from_mm(640, 480, raw.pixels().iter().map(|r| r * 0.125).collect())
    };
    let mirror = handtree_core::Mirror::new(640);
    let mut mirrored_inputs = Vec::new();
    for input in &inputs[..3] {
        let raw = handtree_data::read_depth_png(Path::new(input), handtree_data::DepthPng::Gray16).unwrap();
        let mm =
            handtree_core::DepthImage::from_mm(640, 480, raw.pixels().iter().map(|r| r * 0.125).collect());
        let mut out = handtree_core::DepthImage::zeros(0, 0);
        mirror.depth_into(&mm, &mut out);
        let path = mirrored_dir.join(Path::new(input).file_name().unwrap());
        handtree_data::png_depth::write_raw_depth_png(&path, &out, 0.125).unwrap();
        mirrored_inputs.push(path.display().to_string());
    }
    let predict_hand = |hand: &str, frames: &[String], out: &Path| {
        let mut args = vec!["predict", "--model", s(&run), "--camera", s(&centred), "--hand", hand];
        args.extend(["--out", s(out), "--input"]);
        args.extend(frames.iter().map(String::as_str));
        ok(&handtree(&args));
        let text = std::fs::read_to_string(out.join("predictions_uvd.txt")).unwrap();
        text.split_whitespace().map(|v| v.parse::<f64>().unwrap()).collect::<Vec<_>>()
    };
    let right = predict_hand("right", &inputs[..3], &dir.path().join("right"));
    let left = predict_hand("left", &mirrored_inputs, &dir.path().join("left"));
    assert_eq!(right.len(), left.len());
    for (k, (r, l)) in right.iter().zip(&left).enumerate() {
        let want = if k % 3 == 0 { 639.0 - r } else { *r };
        assert!((l - want).abs() < 2e-3, "value {k}: left {l}, mirrored right {want}");
    }
    // The live path's two calls (refine a centre, predict at it), frame by frame, likewise.
    let load = |hand| {
        handtree_model::inference::Predictor::load(
            &run,
            handtree_model::Device::Cpu,
            handtree_model::model::Engine::Libtorch,
        )
        .unwrap()
        .with_hand(hand)
    };
    let (as_right, as_left) = (load(handtree_core::Hand::Right), load(handtree_core::Hand::Left));
    let (mut right_finder, mut left_finder) =
        (as_right.centre_finder(1).unwrap(), as_left.centre_finder(1).unwrap());
    let intrinsics =
        handtree_core::CameraIntrinsics { fx: 475.065948, fy: -475.065857, cx: 319.5, cy: 245.287079 };
    for (input, mirrored) in inputs[..3].iter().zip(&mirrored_inputs) {
        let (depth, flipped) = (read_mm(Path::new(input)), read_mm(Path::new(mirrored)));
        let coarse = handtree_core::estimate_centre(&depth, &intrinsics, &Default::default()).unwrap();
        // The hand score's choice among the candidates is the mirrored frame's too.
        let most = right_finder.candidates();
        let mut candidates = handtree_core::hand_candidates_with(
            &depth,
            &intrinsics,
            &Default::default(),
            &mut Default::default(),
            most,
        );
        let mut flipped_candidates: Vec<[f64; 3]> = candidates.iter().map(|&c| mirror.point(c)).collect();
        let p = handtree_core::CentreParams::default();
        assert_eq!(
            right_finder.choose(&depth, &intrinsics, &p, &mut candidates),
            left_finder.choose(&flipped, &intrinsics, &p, &mut flipped_candidates)
        );
        let c = right_finder.refine(&depth, &intrinsics, coarse);
        let c_left = left_finder.refine(&flipped, &intrinsics, mirror.point(coarse));
        assert!((0..3).all(|k| (mirror.point(c)[k] - c_left[k]).abs() < 1e-6), "{c:?} vs {c_left:?}");
        let r = as_right.predict_at(&depth, &intrinsics, c).unwrap().joints;
        let l = as_left.predict_at(&flipped, &intrinsics, c_left).unwrap().joints;
        for (a, b) in r.iter().zip(&l) {
            assert!((0..3).all(|k| (mirror.point(*a)[k] - b[k]).abs() < 1e-6), "{a:?} vs {b:?}");
        }
    }
    let o = handtree(&["predict", "--model", s(&run), "--hand", "both", "--input", &inputs[0]]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("right, left"), "{}", stderr(&o));

    // live: the folder replayed as the camera.
    let record = dir.path().join("live");
    let port = free_port().to_string();
    ok(&handtree(&[
        "live",
        "--model",
        s(&run),
        "--source",
        s(&test),
        "--camera",
        s(&camera),
        "--fps",
        "0",
        "--port",
        &port,
        "--record",
        s(&record),
    ]));
    let live: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(record.join("live.json")).unwrap()).unwrap();
    assert_eq!(live["frames"].as_u64(), Some(8), "{live}");
    assert_eq!(live["unreadable"].as_u64(), Some(0), "{live}");

    // A camera file of another size: refused by both, naming the frame and the camera file.
    let small = small_camera(dir.path());
    let none = dir.path().join("none");
    let o = handtree(&[
        "predict",
        "--model",
        s(&run),
        "--camera",
        s(&small),
        "--out",
        s(&none),
        "--input",
        &inputs[0],
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains("depth_000000.png") && err.contains("small.toml") && err.contains("640x480"),
        "{err}"
    );
    assert!(!none.exists());
    let o = handtree(&[
        "live",
        "--model",
        s(&run),
        "--source",
        s(&test),
        "--camera",
        s(&small),
        "--fps",
        "0",
        "--port",
        &port,
        "--record",
        s(&none),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("small.toml") && stderr(&o).contains("320x240"), "{}", stderr(&o));
    assert!(!none.exists());
}
