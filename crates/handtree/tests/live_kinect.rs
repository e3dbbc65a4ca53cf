//! The Kinect v1 source (`handtree live --source kinect`, cargo feature `libfreenect`) replayed
//! by libfreenect's fakenect from a recording of a synthetic sequence: every recorded frame
//! arrives, in order, converted from the sensor's raw 11-bit disparity to mm, and the session
//! ends when the recording does. Its predictions equal those of a plain replay of the same
//! frames (the disparity round trip applied), so the source is exactly the frames it was given.
//!
//! Needs Debian's libfreenect-dev (the library and fakenect); CI installs it and runs this test
//! with `--features libfreenect`.
#![cfg(feature = "libfreenect")]

mod common;

use std::path::PathBuf;
use std::process::Command;

use common::{free_port, handtree, live_fixtures, ok, stderr};
use handtree_data::kinect::{kinect_raw_to_mm, mm_to_kinect_raw, write_fakenect_frame};
use handtree_data::nyu;

/// The folder of Debian's fakenect library (`/usr/lib/<arch>/fakenect`).
fn fakenect_dir() -> PathBuf {
    std::fs::read_dir("/usr/lib")
        .unwrap()
        .flatten()
        .map(|e| e.path().join("fakenect"))
        .find(|p| p.join("libfreenect.so.0.5").exists() || p.join("libfreenect.so").exists())
        .expect("fakenect is not installed (apt install libfreenect-dev)")
}

#[test]
fn a_fakenect_recording_plays_through_live_as_the_same_frames() {
    let dir = tempfile::tempdir().unwrap();
    let (run, seq) = live_fixtures(dir.path(), 60);
    let (run, seq) = (PathBuf::from(run), PathBuf::from(seq));
    // The sequence as a fakenect recording at 30 frames/s, and the same frames after the
    // disparity round trip as a plain folder.
    let (dump, plain) = (dir.path().join("dump"), dir.path().join("plain"));
    std::fs::create_dir_all(&plain).unwrap();
    for k in 0..60 {
        let name = nyu::depth_file_name(0, k);
        let depth = nyu::read_depth(&seq.join(&name)).unwrap();
        write_fakenect_frame(&dump, &depth, 1000.0 + k as f64 / 30.0, k as u32).unwrap();
        let round: Vec<f32> =
            depth.pixels().iter().map(|&mm| kinect_raw_to_mm(mm_to_kinect_raw(mm))).collect();
        let round = handtree_core::DepthImage::from_mm(depth.width(), depth.height(), round);
        nyu::write_depth(&plain.join(&name), &round).unwrap();
    }
    let (rec_kinect, rec_plain) = (dir.path().join("rec-kinect"), dir.path().join("rec-plain"));
    let port = free_port().to_string();
    let o = Command::new(env!("CARGO_BIN_EXE_handtree"))
        .args(["live", "--model", run.to_str().unwrap(), "--source", "kinect", "--port", &port])
        .args(["--record", rec_kinect.to_str().unwrap()])
        .env("LD_LIBRARY_PATH", fakenect_dir())
        .env("FAKENECT_PATH", &dump)
        .output()
        .unwrap();
    ok(&o);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("Kinect 0 through libfreenect"), "{out}");
    assert!(out.contains("60 frames in"), "every recorded frame arrives: {out}");
    common::plain_replay(&run, &plain, &port, &rec_plain);
    common::assert_same_predictions(&rec_kinect, &rec_plain, "the Kinect source");
    // A camera file of another size is refused, naming the source.
    let cam = common::small_camera(dir.path());
    let o = Command::new(env!("CARGO_BIN_EXE_handtree"))
        .args([
            "live",
            "--model",
            run.to_str().unwrap(),
            "--source",
            "kinect:0",
            "--camera",
            cam.to_str().unwrap(),
        ])
        .env("LD_LIBRARY_PATH", fakenect_dir())
        .env("FAKENECT_PATH", &dump)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(stderr(&o).contains("kinect:0") && stderr(&o).contains("640x480"), "{}", stderr(&o));
    let o = handtree(&["live", "--model", run.to_str().unwrap(), "--source", "kinect:x"]);
    assert!(!o.status.success() && stderr(&o).contains("kinect:N"), "{}", stderr(&o));
}
