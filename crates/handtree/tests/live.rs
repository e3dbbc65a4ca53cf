//! `handtree live` end to end: a tiny-preset run replaying a synthetic sequence, the page loaded
//! in headless Chromium (Debian's `chromium`): a screenshot, the page's frame rate and frames
//! shown; the recording in the field's format scored by `handtree eval`; an unreadable frame
//! skipped with a warning; a port in use refused by name.
//!
//! Without Chromium the browser part is skipped, saying so, unless HANDTREE_REQUIRE_CHROMIUM is
//! set (CI installs Chromium and sets it).

mod common;

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{free_port, handtree, live_fixtures, ok, stderr};

fn chromium() -> Option<&'static str> {
    let found = ["chromium", "chromium-browser", "google-chrome"]
        .into_iter()
        .find(|c| Command::new(c).arg("--version").output().is_ok_and(|o| o.status.success()));
    if found.is_none() {
        assert!(std::env::var_os("HANDTREE_REQUIRE_CHROMIUM").is_none(), "chromium is not installed");
        eprintln!("browser part skipped: no chromium (apt install chromium)");
    }
    found
}

/// `handtree live ARGS`, once it serves its page: the process and its stdout.
fn serving(args: &[&str]) -> (std::process::Child, BufReader<std::process::ChildStdout>) {
    let mut live = Command::new(env!("CARGO_BIN_EXE_handtree"))
        .arg("live")
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdout = BufReader::new(live.stdout.take().unwrap());
    let mut line = String::new();
    let t0 = Instant::now();
    while !line.contains("serving http://") {
        line.clear();
        assert!(stdout.read_line(&mut line).unwrap() > 0, "live ended before serving");
        assert!(t0.elapsed() < Duration::from_secs(60));
    }
    (live, stdout)
}

#[test]
fn live_streams_a_sequence_to_a_browser_and_records_it() {
    let dir = tempfile::tempdir().unwrap();
    let (run, seq) = live_fixtures(dir.path(), 240);
    // One damaged frame: skipped with a warning, the stream goes on.
    std::fs::write(Path::new(&seq).join("depth_1_0000050.png"), b"damaged").unwrap();
    let record = dir.path().join("rec");
    let port = free_port();
    let port_s = port.to_string();
    let (mut live, mut stdout) = serving(&[
        "--model",
        &run,
        "--source",
        &seq,
        "--port",
        &port_s,
        "--fps",
        "30",
        "--record",
        record.to_str().unwrap(),
    ]);
    let url = format!("http://127.0.0.1:{port}/");
    // A second session on the same port is refused, naming it.
    let o = handtree(&["live", "--model", &run, "--source", &seq, "--port", &port.to_string()]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains(&format!("port {port}")), "{}", stderr(&o));

    let shot = dir.path().join("page.png");
    let browser = chromium();
    if let Some(chromium) = browser {
        let headless =
            ["--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--window-size=1400,800"];
        // The page in real time for 3 s: it draws the stream and reports its frame rate.
        let mut page = Command::new(chromium)
            .args(headless)
            .args(["--remote-debugging-port=0", &url])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_secs(3));
        let _ = page.kill();
        let _ = page.wait();
        // And a picture of it.
        let o = Command::new(chromium)
            .args(headless)
            .arg(format!("--screenshot={}", shot.display()))
            .args(["--virtual-time-budget=1500", &url])
            .output()
            .unwrap();
        assert!(shot.is_file(), "no screenshot: {}", String::from_utf8_lossy(&o.stderr));
    }
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut stdout, &mut rest).unwrap();
    let status = live.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(live.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(status.success(), "live failed: {err}\n{rest}");

    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(record.join("live.json")).unwrap()).unwrap();
    let n = |k: &str| summary[k].as_u64().unwrap();
    // At 30 frames/s a loaded machine may drop the damaged frame instead of reading it; when
    // it was read, it was skipped with a warning naming it. (The full-speed session below
    // reads every frame.)
    assert!(n("unreadable") <= 1, "{summary}");
    if n("unreadable") == 1 {
        assert!(err.contains("frame 49 skipped") && err.contains("depth_1_0000050.png"), "{err}");
    }
    assert_eq!(n("frames") + n("dropped") + n("unreadable"), 240, "{summary}");
    // A hand in most handled frames (how many are handled at 30 frames/s depends on the
    // machine's load: the rest are counted as dropped, checked above).
    assert!(n("frames") > 0 && n("predicted") * 10 >= n("frames") * 8, "{summary}");
    assert!(summary["mean_error_mm"].as_f64().unwrap().is_finite());
    // Every handled frame of the replay has labels; the tracked ones are among the predicted.
    assert_eq!(n("labelled_frames"), n("frames"), "{summary}");
    assert!(n("tracked_frames") <= n("predicted"), "{summary}");
    assert!(summary["stages"]["infer_ms"].as_f64().unwrap() > 0.0);
    if browser.is_some() {
        let page = &summary["page"];
        assert!(page["shown"].as_u64().unwrap() > 0, "the page drew no frame: {summary}");
        assert!(page["fps"].as_f64().unwrap() > 0.0, "{summary}");
        assert!(std::fs::metadata(&shot).unwrap().len() > 10_000, "a blank screenshot");
    }
    // The recording is in the field's format: scored by handtree eval against its labels.
    let o = handtree(&[
        "eval",
        "--dataset",
        "synth",
        "--gt",
        record.join("labels_uvd.txt").to_str().unwrap(),
        "--pred",
        &format!("live={}", record.join("predictions_uvd.txt").display()),
        "--out",
        dir.path().join("eval").to_str().unwrap(),
    ]);
    ok(&o);
    let recorded = std::fs::read_dir(&record)
        .unwrap()
        .filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().starts_with("depth_1_"));
    assert_eq!(recorded.count() as u64, n("predicted"));
    // At full speed every frame is read: the damaged one is skipped with a warning naming it,
    // and the stream goes on to the end.
    let record = dir.path().join("rec-full");
    let o = handtree(&[
        "live",
        "--model",
        &run,
        "--source",
        &seq,
        "--port",
        &port.to_string(),
        "--fps",
        "0",
        "--record",
        record.to_str().unwrap(),
    ]);
    ok(&o);
    assert!(
        stderr(&o).contains("frame 49 skipped") && stderr(&o).contains("depth_1_0000050.png"),
        "{}",
        stderr(&o)
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(record.join("live.json")).unwrap()).unwrap();
    assert_eq!(
        (summary["unreadable"].as_u64(), summary["dropped"].as_u64()),
        (Some(1), Some(0)),
        "{summary}"
    );
    assert_eq!(summary["frames"].as_u64(), Some(239), "{summary}");
    // The session's stages run on threads of their own; what they compute does not depend on
    // how they are scheduled: on one core, where they take turns, the recording is the same.
    if let Ok(taskset) = Command::new("taskset").arg("--version").output()
        && taskset.status.success()
    {
        let one_core = dir.path().join("rec-one-core");
        let o = Command::new("taskset")
            .args(["-c", "0", env!("CARGO_BIN_EXE_handtree"), "live", "--model", &run, "--source", &seq])
            .args(["--port", &port.to_string(), "--fps", "0", "--record", one_core.to_str().unwrap()])
            .output()
            .unwrap();
        ok(&o);
        for file in ["predictions_uvd.txt", "labels_uvd.txt"] {
            let read = |d: &Path| std::fs::read_to_string(d.join(file)).unwrap();
            assert!(read(&record) == read(&one_core), "{file} differs on one core");
        }
    } else {
        eprintln!("taskset not found: the one-core session was skipped");
    }
}

#[test]
fn bad_live_arguments_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nothing");
    let o = handtree(&["live", "--model", "runs/none", "--source", missing.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("nothing"), "{}", stderr(&o));
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let o = handtree(&["live", "--source", empty.to_str().unwrap()]);
    assert!(stderr(&o).contains("no depth frames"), "{}", stderr(&o));
    let o = handtree(&["live", "--source", empty.to_str().unwrap(), "--bind", "lan"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--bind") && stderr(&o).contains("invalid IP address"), "{}", stderr(&o));
    let o = handtree(&["live", "--source", "kinect", "--loop"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--loop") && stderr(&o).contains("kinect"), "{}", stderr(&o));
}

/// A source whose frames turn bad mid-session (truncated, of another size, all zeros): the
/// bad frames are skipped and counted (the empty one finds no hand), and the session goes on
/// to its end.
#[test]
fn frames_that_turn_bad_mid_session_are_skipped_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let (run, seq) = live_fixtures(dir.path(), 24);
    let seq = Path::new(&seq);
    let frame = |n: usize| seq.join(format!("depth_1_{n:07}.png"));
    let bytes = std::fs::read(frame(6)).unwrap();
    std::fs::write(frame(6), &bytes[..bytes.len() / 2]).unwrap();
    let tiny = handtree_core::DepthImage::from_mm(8, 6, vec![500.0; 48]);
    handtree_data::nyu::write_depth(&frame(9), &tiny).unwrap();
    handtree_data::nyu::write_depth(&frame(12), &handtree_core::DepthImage::zeros(640, 480)).unwrap();
    let record = dir.path().join("record");
    let port = free_port().to_string();
    let o = handtree(&[
        "live",
        "--model",
        &run,
        "--source",
        seq.to_str().unwrap(),
        "--fps",
        "0",
        "--port",
        &port,
        "--record",
        record.to_str().unwrap(),
    ]);
    ok(&o);
    let err = stderr(&o);
    assert!(err.contains("depth_1_0000006.png") && err.contains("depth_1_0000009.png"), "{err}");
    let live: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(record.join("live.json")).unwrap()).unwrap();
    assert_eq!(live["unreadable"].as_u64(), Some(2), "{live}");
    assert_eq!(live["frames"].as_u64(), Some(22), "{live}");
    let predicted = live["predicted"].as_u64().unwrap();
    assert!((15..=21).contains(&predicted), "the empty frame has no hand: {live}");
}

/// 32 page clients on one real session, looping a replay at full speed (the CI form of
/// `scripts/live-load.sh` and `scripts/live-soak.sh`): every client gets frames, the replay
/// plays past its end, and Ctrl-C ends the session with its summary, longest gap included.
#[test]
fn thirty_two_page_clients_watch_a_looping_session() {
    let dir = tempfile::tempdir().unwrap();
    let (run, seq) = live_fixtures(dir.path(), 60);
    let port = free_port();
    let port_s = port.to_string();
    let (mut live, mut stdout) =
        serving(&["--model", &run, "--source", &seq, "--fps", "0", "--loop", "--port", &port_s]);
    let watch = Duration::from_secs(3);
    let viewers: Vec<_> = (0..32)
        .map(|_| {
            let (mut ws, _) = tungstenite::connect(format!("ws://127.0.0.1:{port}/ws")).unwrap();
            std::thread::spawn(move || {
                let t0 = Instant::now();
                let mut frames = 0u32;
                while t0.elapsed() < watch {
                    match ws.read() {
                        Ok(tungstenite::Message::Binary(_)) => frames += 1,
                        Ok(_) => {}
                        Err(e) => panic!("viewer: {e}"),
                    }
                }
                frames
            })
        })
        .collect();
    let mut counts: Vec<u32> = viewers.into_iter().map(|v| v.join().unwrap()).collect();
    // SAFETY: sending SIGINT to the child process we started.
    unsafe { libc::kill(live.id() as i32, libc::SIGINT) };
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut stdout, &mut rest).unwrap();
    assert!(live.wait().unwrap().success(), "{rest}");
    counts.sort_unstable();
    let summary = rest.lines().find(|l| l.contains(" frames in ")).unwrap_or_else(|| panic!("{rest}"));
    eprintln!("frames per viewer in 3 s: min {}, median {}; {summary}", counts[0], counts[16]);
    assert!(counts[0] >= 10, "a viewer got {} frames in 3 s", counts[0]);
    let frames: u64 = summary.split_whitespace().next().unwrap().parse().unwrap();
    assert!(frames > 60, "the 60-frame replay did not loop: {summary}");
    assert!(summary.contains("longest gap between frames"), "{summary}");
}
