//! The OpenNI2 source (`handtree live --source FILE.oni`, cargo feature `openni2`) on a
//! recording of a synthetic sequence written by `OniWriter` and played by OpenNI2's own file
//! driver (Debian's libOniFile): every recorded frame arrives, in order, the session ends with
//! the recording, and its predictions equal those of a plain replay of the same frames, so the
//! source is exactly the frames it was given. `handtree synth --sequence --oni` writes the same
//! file. A truncated recording and a camera file of
//! another size are refused, naming the file.
//!
//! Needs Debian's libopenni2-dev; CI installs it and runs this test with `--features openni2`.
#![cfg(feature = "openni2")]

mod common;

use std::path::PathBuf;

use common::{free_port, handtree, live_fixtures, ok, stderr};
use handtree_data::oni::OniWriter;
use handtree_data::{Sensor, nyu};

#[test]
fn an_oni_recording_plays_through_live_as_the_same_frames() {
    let dir = tempfile::tempdir().unwrap();
    let frames = 60;
    let (run, seq) = live_fixtures(dir.path(), frames);
    let (run, seq) = (PathBuf::from(run), PathBuf::from(seq));
    let oni = dir.path().join("seq.oni");
    let mut w = OniWriter::create(&oni, &Sensor::of_dataset(handtree_core::Dataset::Nyu), 30).unwrap();
    for k in 0..frames {
        w.push(&nyu::read_depth(&seq.join(nyu::depth_file_name(0, k))).unwrap()).unwrap();
    }
    w.finish().unwrap();
    // `handtree synth --sequence --oni` writes the same recording of the same frames.
    let again = dir.path().join("again");
    let args = ["synth", "--sequence", "--count", "0", "--test", "60", "--seed", "5", "--oni", "--out"];
    ok(&handtree(&[&args[..], &[again.to_str().unwrap()]].concat()));
    assert!(std::fs::read(again.join("test.oni")).unwrap() == std::fs::read(&oni).unwrap());
    let (rec_oni, rec_plain) = (dir.path().join("rec-oni"), dir.path().join("rec-plain"));
    let port = free_port().to_string();
    let o = handtree(&[
        "live",
        "--model",
        run.to_str().unwrap(),
        "--source",
        oni.to_str().unwrap(),
        "--fps",
        "0",
        "--port",
        &port,
        "--record",
        rec_oni.to_str().unwrap(),
    ]);
    ok(&o);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("OpenNI2 recording") && out.contains("60 frames, 640x480"), "{out}");
    assert!(out.contains("60 frames in"), "every recorded frame arrives: {out}{}", stderr(&o));
    common::plain_replay(&run, &seq, &port, &rec_plain);
    common::assert_same_predictions(&rec_oni, &rec_plain, "the OpenNI2 source");
    // A camera file of another size is refused, naming the recording.
    let cam = common::small_camera(dir.path());
    let o = handtree(&[
        "live",
        "--model",
        run.to_str().unwrap(),
        "--source",
        oni.to_str().unwrap(),
        "--camera",
        cam.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("seq.oni") && stderr(&o).contains("640x480"), "{}", stderr(&o));
    // A truncated recording (its seek table and end cut off, half a frame left) is refused
    // or ends cleanly, never hangs or panics; either way it names the file.
    let bytes = std::fs::read(&oni).unwrap();
    let cut = dir.path().join("cut.oni");
    std::fs::write(&cut, &bytes[..bytes.len() / 2 + 1000]).unwrap();
    let o = handtree(&[
        "live",
        "--model",
        run.to_str().unwrap(),
        "--source",
        cut.to_str().unwrap(),
        "--port",
        &port,
    ]);
    let all = format!("{}{}", String::from_utf8_lossy(&o.stdout), stderr(&o));
    assert!(o.status.code().is_some_and(|c| c == 0 || c == 2), "{all}");
    assert!(all.contains("cut.oni"), "{all}");
}
