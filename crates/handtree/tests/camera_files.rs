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
