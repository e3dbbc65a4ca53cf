//! The RealSense source (`handtree live --source FILE.db3`, cargo feature `realsense`) on a
//! recording of a synthetic sequence made by librealsense itself (its software device and
//! recorder, `scripts/write_realsense_recording.py`) and played by librealsense's playback:
//! every recorded frame arrives, in order, the session ends with the recording, and with the
//! sequence's camera its predictions equal those of a plain replay of the same frames. Without
//! --camera the source takes the stream's intrinsics (fy negated: v up, as the training data).
//!
//! Needs PyPI's pyrealsense2 in .venv (librealsense2 for both the recording script and the
//! source); CI installs it and runs this test with `--features realsense`.
#![cfg(feature = "realsense")]

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{free_port, handtree, live_fixtures, ok, stderr};
use handtree_data::{Sensor, nyu};

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

#[test]
fn a_realsense_recording_plays_through_live_as_the_same_frames() {
    let python = workspace().join(".venv/bin/python");
    let dir = tempfile::tempdir().unwrap();
    let frames = 60;
    let (run, seq) = live_fixtures(dir.path(), frames);
    let (run, seq) = (PathBuf::from(run), PathBuf::from(seq));
    // The sequence's frames, raw, recorded by librealsense with the sequence's camera.
    let camera = Sensor::of_dataset(handtree_core::Dataset::Synth);
    let raw = dir.path().join("frames.u16");
    let mut bytes = Vec::new();
    for k in 0..frames {
        let depth = nyu::read_depth(&seq.join(nyu::depth_file_name(0, k))).unwrap();
        bytes.extend(depth.pixels().iter().flat_map(|&mm| (mm.round() as u16).to_le_bytes()));
    }
    std::fs::write(&raw, bytes).unwrap();
    let rec = dir.path().join("seq.db3");
    let script = workspace().join("scripts/write_realsense_recording.py");
    let o = Command::new(&python)
        .arg(&script)
        .args([
            raw.to_str().unwrap(),
            rec.to_str().unwrap(),
            "--width",
            "640",
            "--height",
            "480",
            "--fps",
            "30",
        ])
        .args(["--fx", &camera.fx.to_string(), "--fy", &(-camera.fy).to_string()])
        .args(["--cx", &camera.cx.to_string(), "--cy", &camera.cy.to_string()])
        .output()
        .unwrap();
    assert!(o.status.success(), "pip install pyrealsense2 into .venv: {}", stderr(&o));
    // The sequence's camera file (its fy as the training data has it).
    let cam = dir.path().join("synth.toml");
    std::fs::write(
        &cam,
        format!(
            "fx = {}\nfy = {}\ncx = {}\ncy = {}\nwidth = 640\nheight = 480\n",
            camera.fx, camera.fy, camera.cx, camera.cy
        ),
    )
    .unwrap();
    let (rec_rs, rec_plain) = (dir.path().join("rec-rs"), dir.path().join("rec-plain"));
    let port = free_port().to_string();
    let (run_s, rec_s) = (run.to_str().unwrap(), rec.to_str().unwrap());
    let o = handtree(
        &["live", "--model", run_s, "--source", rec_s, "--camera", cam.to_str().unwrap()]
            .iter()
            .chain(&["--fps", "0", "--port", &port, "--record", rec_rs.to_str().unwrap()])
            .copied()
            .collect::<Vec<_>>(),
    );
    ok(&o);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("RealSense recording"), "{out}");
    assert!(out.contains("60 frames in"), "every recorded frame arrives: {out}{}", stderr(&o));
    common::plain_replay(&run, &seq, &port, &rec_plain);
    common::assert_same_predictions(&rec_rs, &rec_plain, "the RealSense source");
    // Without --camera: the stream's own intrinsics, v up.
    let o = handtree(&["live", "--model", run_s, "--source", rec_s, "--fps", "0", "--port", &port]);
    ok(&o);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains(&format!("fx {:.1}", camera.fx)), "{out}");
    // A camera file of another size is refused, naming the recording.
    let small = common::small_camera(dir.path());
    let o = handtree(&["live", "--model", run_s, "--source", rec_s, "--camera", small.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("seq.db3") && stderr(&o).contains("640x480"), "{}", stderr(&o));
}
