//! Training end to end through the binary, on the `tiny` preset: kill -9 and --resume give
//! exactly the weights of an uninterrupted run; a diverging loss stops with the step and term;
//! the trained run predicts and is scored with the field's protocol.

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{handtree, ok, refused, stderr, wait_for_checkpoint};

const STEPS: &str = "400";

/// `handtree eval --dataset synth --gt GT --pred PRED --out OUT`.
fn eval_files(gt: &Path, pred: &Path, out: &Path) -> std::process::Output {
    let s = |p: &Path| p.to_str().unwrap().to_string();
    handtree(&["eval", "--dataset", "synth", "--gt", &s(gt), "--pred", &s(pred), "--out", &s(out)])
}

/// The first method's mean error (mm) in an `evaluation.json`.
fn mean_error(path: &Path) -> f64 {
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    json["methods"][0]["mean_error_mm"].as_f64().unwrap()
}

/// `handtree predict --model RUN --out OUT [options] --input FRAMES...`.
fn predict(run: &Path, out: &Path, options: &[&str], frames: &[&str]) -> std::process::Output {
    let mut args = vec!["predict", "--model", run.to_str().unwrap(), "--out", out.to_str().unwrap()];
    args.extend(options);
    args.push("--input");
    args.extend(frames);
    handtree(&args)
}

#[test]
fn kill_minus_9_then_resume_ends_with_the_uninterrupted_weights() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    ok(&handtree(&["train", "--preset", "tiny", "--steps", STEPS, "--out", a.to_str().unwrap()]));

    let mut child = Command::new(env!("CARGO_BIN_EXE_handtree"))
        .args(["train", "--preset", "tiny", "--steps", STEPS, "--out", b.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Kill as soon as a checkpoint is on disk, long before the run ends.
    wait_for_checkpoint(&b);
    std::thread::sleep(Duration::from_millis(30));
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    assert!(!b.join("model.safetensors").exists(), "the run finished before it was killed");
    // What a kill in the middle of a checkpoint write leaves (a pid above Linux's pid_max is
    // never alive); the kill above may leave one of its own.
    let stale = b.join(".checkpoint.safetensors.tmp4294967295");
    std::fs::write(&stale, b"half a checkpoint").unwrap();

    let o =
        handtree(&["train", "--preset", "tiny", "--steps", STEPS, "--out", b.to_str().unwrap(), "--resume"]);
    ok(&o);
    let temps: Vec<_> = std::fs::read_dir(&b)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp"))
        .collect();
    assert!(temps.is_empty(), "the resume kept the dead writers' temporary files: {temps:?}");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(!stdout.contains(&format!("({STEPS} this session")), "the resumed run started over: {stdout}");
    let (wa, wb) = (
        std::fs::read(a.join("model.safetensors")).unwrap(),
        std::fs::read(b.join("model.safetensors")).unwrap(),
    );
    assert!(wa == wb, "resumed weights differ from the uninterrupted run's");
    // The metrics log has one validation line per 50 steps, none repeated.
    let lines = std::fs::read_to_string(b.join("metrics.jsonl")).unwrap();
    let steps: Vec<u64> = lines
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["step"].as_u64().unwrap())
        .collect();
    assert_eq!(steps, (1..=8).map(|k| k * 50).collect::<Vec<_>>());
}

/// A finished run resumed with a larger `--steps` trains on from its last checkpoint, its
/// passed learning-rate drop kept: it ends with exactly the weights of a run trained that long
/// from the start with the same drop. A step count below the steps taken, a drop moved among
/// them or a setting outside the schedule is refused by name and leaves the run as it was.
#[test]
fn a_finished_run_trains_on_to_a_larger_step_count() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let train = |out: &Path, steps: &str, extra: &[&str]| {
        let mut args = vec!["train", "--preset", "tiny", "--steps", steps, "--out", out.to_str().unwrap()];
        args.extend(["--set", "train.lr_steps=[60]", "--set", "train.eval_every=50"]);
        args.extend(extra);
        handtree(&args)
    };
    ok(&train(&a, "200", &[]));
    ok(&train(&b, "100", &[]));
    let o = train(&b, "200", &["--resume"]);
    ok(&o);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("steps 100 -> 200 (learning-rate drops [60] -> [60]; 100 taken)"), "{stdout}");
    assert!(stdout.contains("(100 this session"), "{stdout}");
    let weights = |run: &Path| std::fs::read(run.join("model.safetensors")).unwrap();
    assert!(weights(&a) == weights(&b), "the extended run's weights differ from the longer run's");

    let config = std::fs::read(b.join("config.toml")).unwrap();
    let o = train(&b, "150", &["--resume"]);
    refused(&o, &["checkpoint.safetensors: has taken 200 steps"]);
    assert!(std::fs::read(b.join("config.toml")).unwrap() == config, "a refused change rewrote config.toml");

    // A --set on resume may change the schedule ahead, never what the run has computed.
    let resume_refused = |extra: &[&str], says: &str| {
        refused(&train(&b, "200", &[&["--resume"], extra].concat()), &[says]);
        assert!(
            std::fs::read(b.join("config.toml")).unwrap() == config,
            "a refused change rewrote config.toml"
        );
    };
    resume_refused(&["--set", "model.dropout=0.5"], "a resumed run keeps its model: only train.steps");
    resume_refused(&["--set", "train.momentum=0.5"], "keeps its other train settings");
    resume_refused(&["--set", "train.lr_steps=[30]"], "learning-rate drops among them ([60]) cannot move");
    let o = train(&b, "300", &["--resume", "--set", "train.lr_steps=[60, 250]"]);
    ok(&o);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("steps 200 -> 300 (learning-rate drops [60] -> [60, 250]; 200 taken)"),
        "{stdout}"
    );

    // A time budget given on resume is the whole run's, written into its configuration.
    let o = handtree(&["train", "--out", b.to_str().unwrap(), "--resume", "--minutes", "5"]);
    ok(&o);
    assert!(String::from_utf8_lossy(&o.stdout).contains("time budget 0 -> 5 minutes for the whole run"));
    let text = std::fs::read_to_string(b.join("config.toml")).unwrap();
    assert!(text.lines().any(|l| l == "minutes = 5.0"), "{text}");

    // Weight averaging set on resume, ahead of the steps taken and beyond the preset's 200 steps
    // (the settings are the run's, not the preset's): 1000 steps, the mean of the checkpoints
    // at 900, 920, ..., 1000. A spent budget first moves the end without a step.
    let resume = |extra: &[&str]| {
        handtree(&[&["train", "--preset", "tiny", "--out", b.to_str().unwrap(), "--resume"], extra].concat())
    };
    ok(&resume(&["--steps", "1000", "--minutes", "1e-9"]));
    let o = resume(&["--minutes", "0", "--set", "train.average_from=900"]);
    ok(&o);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("weights averaged from step 0 -> 900"), "{stdout}");
    assert!(stdout.contains("1000 steps (700 this session"), "{stdout}");
    assert!(stdout.contains("(the mean of the weights at 6 checkpoints, train.average_from)"), "{stdout}");
}

#[test]
fn a_diverging_loss_stops_the_run_naming_step_and_term() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("diverge.toml");
    let run = dir.path().join("run");
    // The tiny preset with an absurd learning rate and no clipping.
    ok(&handtree(&[
        "train",
        "--preset",
        "tiny",
        "--steps",
        "1",
        "--out",
        dir.path().join("seed").to_str().unwrap(),
    ]));
    let text = std::fs::read_to_string(dir.path().join("seed/config.toml")).unwrap();
    let text = text
        .replace("\nlr = 0.01\n", "\nlr = 1000000.0\n")
        .replace("clip_grad_norm = 10.0", "clip_grad_norm = 0.0")
        .replace("\nsteps = 1\n", "\nsteps = 50\n");
    assert!(text.contains("lr = 1000000.0") && text.contains("steps = 50"), "{text}");
    std::fs::write(&config, text).unwrap();
    let o = handtree(&["train", "--config", config.to_str().unwrap(), "--out", run.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("error: step ") && err.contains("loss term") && err.contains("not finite"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn a_trained_run_predicts_and_is_scored() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    ok(&handtree(&["train", "--preset", "tiny", "--steps", "60", "--out", run.to_str().unwrap()]));
    let o = handtree(&["eval", "--model", run.to_str().unwrap(), "--frames", "40"]);
    ok(&o);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("tiny/full"));
    // The shipped real NYU frames, beside the synthetic score: a canonical hand is scored on
    // NYU's 11 finger joints, six frames.
    assert!(stdout.contains("real NYU frames (6, finger11)"), "{stdout}");
    let real: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("report/real_nyu.json")).unwrap()).unwrap();
    assert_eq!(real["per_frame_mm"].as_array().unwrap().len(), 6);
    for f in [
        "evaluation.json",
        "success_max.png",
        "per_joint.png",
        "training_curve.png",
        "predictions.png",
        "predictions_uvd.txt",
        "labels_uvd.txt",
    ] {
        assert!(run.join("report").join(f).is_file(), "{f}");
    }
    // The written predictions score the same through the file-based evaluator.
    let report = run.join("report");
    ok(&eval_files(
        &report.join("labels_uvd.txt"),
        &report.join("predictions_uvd.txt"),
        &dir.path().join("e"),
    ));
    let from_model = mean_error(&report.join("evaluation.json"));
    let from_files = mean_error(&dir.path().join("e/evaluation.json"));
    assert!((from_model - from_files).abs() < 0.01, "{from_model} vs {from_files}");

    // predict on frames written by `handtree synth`.
    let synth = dir.path().join("synth");
    ok(&handtree(&["synth", "--count", "1", "--test", "3", "--out", synth.to_str().unwrap()]));
    let frames: Vec<String> =
        (1..=3).map(|i| synth.join(format!("test/depth_1_{i:07}.png")).display().to_string()).collect();
    let out = dir.path().join("pred");
    let frames: Vec<&str> = frames.iter().map(String::as_str).collect();
    ok(&predict(&run, &out, &[], &frames));
    let text = std::fs::read_to_string(out.join("predictions_uvd.txt")).unwrap();
    assert_eq!(text.lines().count(), 3);
    assert!(text.lines().all(|l| l.split_whitespace().count() == 63));
    assert!(out.join("depth_1_0000002_overlay.png").is_file());
    // A missing frame is an error naming it, and nothing is written.
    let out2 = dir.path().join("pred2");
    let o = predict(&run, &out2, &[], &["/nonexistent.png"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent.png"));
    assert!(!out2.exists());

    // Both inference engines give the same predictions (ONNX Runtime where it is installed).
    if std::env::var_os("HANDTREE_REQUIRE_ORT").is_some() || handtree_model::onnx_engine::available().is_ok()
    {
        let lines = |engine: &str| -> Vec<f64> {
            let out = dir.path().join(format!("pred_{engine}"));
            ok(&predict(&run, &out, &["--engine", engine], &frames));
            let text = std::fs::read_to_string(out.join("predictions_uvd.txt")).unwrap();
            text.split_whitespace().map(|v| v.parse().unwrap()).collect()
        };
        let (a, b) = (lines("libtorch"), lines("onnxruntime"));
        assert_eq!(a.len(), b.len());
        let diff = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
        assert!(diff < 1e-2, "the engines' predictions differ by {diff} (px or mm)");
        // int8: quantised on the run's training crops once, kept in the run folder, near fp32.
        assert!(!run.join("model_int8.onnx").exists());
        let c = lines("onnxruntime-int8");
        assert!(run.join("model_int8.onnx").is_file(), "the int8 graph is kept in the run folder");
        // A 60-step network's int8 graph: 1.2 px or mm apart on average, the largest of its
        // 189 values 3-6 (2026-12-23).
        let diffs: Vec<f64> = a.iter().zip(&c).map(|(x, y)| (x - y).abs()).collect();
        let (mean, most) =
            (diffs.iter().sum::<f64>() / diffs.len() as f64, diffs.iter().copied().fold(0.0, f64::max));
        assert!(
            most > 0.0 && mean < 2.0 && most < 10.0,
            "int8 predictions differ from fp32 by {mean} on average, {most} at most (px or mm)"
        );
        // A damaged int8 graph (newer than the weights, so it is not rebuilt) is an error naming it.
        std::fs::write(run.join("model_int8.onnx"), b"not an onnx file").unwrap();
        let bad = dir.path().join("pred_bad");
        let o = predict(&run, &bad, &["--engine", "onnxruntime-int8"], &frames);
        assert_eq!(o.status.code(), Some(2));
        assert!(stderr(&o).contains("model_int8.onnx") && !stderr(&o).contains("panicked"), "{}", stderr(&o));
        assert!(!bad.exists(), "nothing is written");
        // The centre network runs in int8 too where the run's configuration asks for it
        // (`centre.int8`): quantised once and kept in the run folder; a damaged graph is an
        // error naming it.
        std::fs::remove_file(run.join("model_int8.onnx")).unwrap();
        assert!(!run.join("centre_int8.onnx").exists(), "the centre network stays fp32 unless asked");
        let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
        assert!(config.contains("[centre]\n"));
        std::fs::write(run.join("config.toml"), config.replace("[centre]\n", "[centre]\nint8 = true\n"))
            .unwrap();
        let out = dir.path().join("pred_centre_int8");
        ok(&predict(&run, &out, &["--engine", "onnxruntime-int8"], &frames));
        assert!(run.join("centre_int8.onnx").is_file() && run.join("centre_fine_int8.onnx").is_file());
        let text = std::fs::read_to_string(out.join("predictions_uvd.txt")).unwrap();
        let d: Vec<f64> = text.split_whitespace().map(|v| v.parse().unwrap()).collect();
        let diff = c.iter().zip(&d).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
        assert!(d.len() == c.len() && diff < 30.0, "int8 centres move predictions by {diff} (px or mm)");
        std::fs::write(run.join("centre_fine_int8.onnx"), b"not an onnx file").unwrap();
        let o = predict(&run, &bad, &["--engine", "onnxruntime-int8"], &frames);
        assert_eq!(o.status.code(), Some(2));
        assert!(
            stderr(&o).contains("centre_fine_int8.onnx") && !stderr(&o).contains("panicked"),
            "{}",
            stderr(&o)
        );
        assert!(!bad.exists(), "nothing is written");
        std::fs::write(run.join("config.toml"), config).unwrap();
    }

    // The network exported in both formats; bad arguments are errors naming what is wrong.
    for format in ["onnx", "safetensors"] {
        let file = dir.path().join(format!("net.{format}"));
        let o = handtree(&[
            "export",
            "--model",
            run.to_str().unwrap(),
            "--format",
            format,
            "--out",
            file.to_str().unwrap(),
        ]);
        ok(&o);
        assert!(std::fs::metadata(&file).unwrap().len() > 10_000, "{format}");
    }
    let o = handtree(&["export", "--model", "/nonexistent-run", "--format", "onnx", "--out", "/tmp/x.onnx"]);
    refused(&o, &["/nonexistent-run"]);
    let o = handtree(&["export", "--model", run.to_str().unwrap(), "--format", "pt", "--out", "/tmp/x.pt"]);
    refused(&o, &["onnx", "safetensors"]);
}

#[test]
fn the_demo_runs_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let o = handtree(&["demo", "--minutes", "0.03", "--frames", "16", "--out", out.to_str().unwrap()]);
    ok(&o);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("1/3") && stdout.contains("3/3") && stdout.contains("cpu/demo"), "{stdout}");
    for f in [
        "synthetic_hands.png",
        "model.safetensors",
        "report/table.txt",
        "report/training_curve.png",
        "report/predictions.png",
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
}

#[test]
fn a_time_budget_ends_the_run_with_a_validation_point_and_a_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let budget = ["train", "--preset", "tiny", "--steps", "1000000", "--minutes", "0.02", "--out"];
    let args = |resume: bool| {
        let mut a = budget.to_vec();
        a.push(run.to_str().unwrap());
        if resume {
            a.push("--resume");
        }
        a
    };
    ok(&handtree(&args(false)));
    let lines = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
    let last: serde_json::Value = serde_json::from_str(lines.lines().last().unwrap()).unwrap();
    let step = last["step"].as_u64().unwrap();
    assert!(step > 0 && step < 1_000_000, "{step}");
    assert!(last["val_mean_mm"].as_f64().unwrap().is_finite());
    assert!(last["seconds"].as_f64().unwrap() >= 1.2);
    assert!(run.join("checkpoint.safetensors").is_file() && run.join("model.safetensors").is_file());
    // Resuming a finished budget trains nothing more and logs nothing twice.
    ok(&handtree(&args(true)));
    assert_eq!(std::fs::read_to_string(run.join("metrics.jsonl")).unwrap(), lines);
}

#[test]
fn a_cuda_device_trains_where_there_is_one_and_is_a_clear_error_where_not() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let o = handtree(&[
        "train",
        "--preset",
        "tiny",
        "--steps",
        "20",
        "--device",
        "cuda",
        "--out",
        run.to_str().unwrap(),
    ]);
    if handtree_model::cuda_available() {
        ok(&o);
        assert!(run.join("model.safetensors").is_file());
    } else {
        assert_eq!(o.status.code(), Some(2));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains("--device cuda"), "{err}");
        assert!(!run.join("model.safetensors").exists());
    }
}

#[test]
fn bad_run_arguments_are_refused_before_anything_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o = out.to_str().unwrap();
    for (args, needle) in [
        (vec!["demo", "--minutes", "0"], "--minutes"),
        (vec!["demo", "--minutes", "NaN"], "--minutes"),
        (vec!["demo", "--frames", "0"], "--frames"),
        (vec!["train", "--preset", "tiny", "--minutes=-1"], "minutes -1"),
        (vec!["train", "--preset", "tiny", "--minutes", "inf"], "minutes inf"),
        (vec!["train", "--preset", "tiny", "--steps", "0"], "steps"),
        (vec!["train", "--preset", "tiny", "--set", "train.average_from=201"], "average_from 201"),
    ] {
        let mut a = args.clone();
        a.extend(["--out", o]);
        let r = handtree(&a);
        assert_eq!(r.status.code(), Some(2), "{a:?}");
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(err.contains(needle), "{a:?}: {err}");
        assert!(!out.exists(), "{a:?} wrote {}", out.display());
    }
}

/// One path from a frame to a score: `predict` (no centres given) on the run's held-out frames
/// as `handtree synth` writes them, scored by `handtree eval`, equals `eval --model`.
#[test]
fn predict_on_held_out_frames_and_eval_model_agree() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    ok(&handtree(&[
        "train",
        "--preset",
        "tiny",
        "--steps",
        "40",
        "--seed",
        "9",
        "--out",
        run.to_str().unwrap(),
    ]));
    for f in ["centre.safetensors", "centre.json"] {
        assert!(run.join(f).is_file(), "{f}");
    }
    let n = 24;
    let synth = dir.path().join("synth");
    ok(&handtree(&[
        "synth",
        "--seed",
        "9",
        "--count",
        "0",
        "--test",
        &n.to_string(),
        "--out",
        synth.to_str().unwrap(),
    ]));
    let frames: Vec<String> =
        (0..n).map(|i| synth.join(format!("test/depth_1_{:07}.png", i + 1)).display().to_string()).collect();
    let pred = dir.path().join("pred");
    let frames: Vec<&str> = frames.iter().map(String::as_str).collect();
    let o = predict(&run, &pred, &[], &frames);
    ok(&o);
    assert!(String::from_utf8_lossy(&o.stdout).contains("centres: depth, refined"));
    let e = dir.path().join("e");
    ok(&eval_files(&synth.join("test/labels_uvd.txt"), &pred.join("predictions_uvd.txt"), &e));
    ok(&handtree(&["eval", "--model", run.to_str().unwrap(), "--frames", &n.to_string()]));
    let (files, model) =
        (mean_error(&e.join("evaluation.json")), mean_error(&run.join("report/evaluation.json")));
    assert!((files - model).abs() < 0.01, "predict + eval {files} vs eval --model {model}");

    // So with re-centred crops (`model.recentre`): both score the same further crops.
    let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
    std::fs::write(run.join("config.toml"), config.replacen("recentre = 0", "recentre = 1", 1)).unwrap();
    let (pred2, e2) = (dir.path().join("pred2"), dir.path().join("e2"));
    ok(&predict(&run, &pred2, &[], &frames));
    ok(&eval_files(&synth.join("test/labels_uvd.txt"), &pred2.join("predictions_uvd.txt"), &e2));
    ok(&handtree(&["eval", "--model", run.to_str().unwrap(), "--frames", &n.to_string()]));
    let (files2, model2) =
        (mean_error(&e2.join("evaluation.json")), mean_error(&run.join("report/evaluation.json")));
    assert!((files2 - model2).abs() < 0.01, "re-centred: predict + eval {files2} vs eval --model {model2}");
    assert_ne!(files2, files, "the further crops changed nothing");
    std::fs::write(run.join("config.toml"), config).unwrap();
    ok(&handtree(&["eval", "--model", run.to_str().unwrap(), "--frames", &n.to_string()]));

    // The ground-truth diagnostic is labelled and kept apart; it differs from the user's path.
    let o = handtree(&[
        "eval",
        "--model",
        run.to_str().unwrap(),
        "--frames",
        &n.to_string(),
        "--centre",
        "ground-truth",
    ]);
    ok(&o);
    assert!(String::from_utf8_lossy(&o.stdout).contains("diagnostic: ground-truth centres"));
    let gt = mean_error(&run.join("report-ground-truth-centres/evaluation.json"));
    assert_ne!(gt, model);

    // A centres file with too few lines, or a non-finite value, names the file (and line).
    let short = dir.path().join("short.txt");
    std::fs::write(&short, "320 240 700\n").unwrap();
    let p2 = dir.path().join("p2");
    let with_centres = || predict(&run, &p2, &["--centres", short.to_str().unwrap()], &frames[..2]);
    let o = with_centres();
    refused(&o, &["short.txt: 1 centres for 2 frames"]);
    std::fs::write(&short, "320 240 700\n320 NaN 700\n").unwrap();
    let o = with_centres();
    refused(&o, &["short.txt:2"]);
    assert!(!p2.exists());
    // A complete centres file is accepted.
    std::fs::write(&short, "320 240 700\n320 240 700\n").unwrap();
    ok(&with_centres());

    // A run folder from before the centre network still loads: depth-only centres, said once.
    std::fs::remove_file(run.join("centre.safetensors")).unwrap();
    let o = handtree(&["eval", "--model", run.to_str().unwrap(), "--frames", "8"]);
    ok(&o);
    assert_eq!(stderr(&o).matches("has no centre network").count(), 1, "{}", stderr(&o));
}

/// A frame with no hand in it is an error naming the frame, exit 2, nothing written.
#[test]
fn a_frame_without_a_hand_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    ok(&handtree(&["train", "--preset", "tiny", "--steps", "10", "--out", run.to_str().unwrap()]));
    let empty = dir.path().join("empty.png");
    // An NYU frame with no reading anywhere.
    handtree_data::nyu::write_depth(&empty, &handtree_core::DepthImage::zeros(640, 480)).unwrap();
    let out = dir.path().join("p");
    let o = predict(&run, &out, &[], &[empty.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("empty.png") && stderr(&o).contains("hand centre"), "{}", stderr(&o));
    assert!(!out.exists());
}

/// The short form of scripts/kill-resume.sh: kill -9 at moments drawn over the whole run
/// (checkpoint writes included), then `--resume`, again and again: the run ends with the
/// weights of an uninterrupted one.
#[test]
fn kill_minus_9_at_random_moments_then_resume_ends_with_the_same_weights() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let t0 = std::time::Instant::now();
    ok(&handtree(&["train", "--preset", "tiny", "--steps", STEPS, "--out", a.to_str().unwrap()]));
    let whole = t0.elapsed();
    // Moments spread over the run, from a fixed seed (a splitmix step per kill).
    let mut state = 0x5EED_u64;
    let mut kills = 0;
    for _ in 0..4 {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let unit =
            ((state ^ (state >> 31)).wrapping_mul(0xBF58_476D_1CE4_E5B9) >> 11) as f64 / (1u64 << 53) as f64;
        let mut args = vec!["train", "--preset", "tiny", "--steps", STEPS, "--out", b.to_str().unwrap()];
        if b.join("config.toml").exists() {
            args.push("--resume");
        }
        let mut child = Command::new(env!("CARGO_BIN_EXE_handtree"))
            .args(&args)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(whole.mul_f64(0.2 + 0.6 * unit));
        if child.try_wait().unwrap().is_none() {
            child.kill().unwrap(); // SIGKILL
            kills += 1;
        }
        child.wait().unwrap();
        if b.join("model.safetensors").exists() {
            break;
        }
    }
    let mut args = vec!["train", "--preset", "tiny", "--steps", STEPS, "--out", b.to_str().unwrap()];
    if b.join("config.toml").exists() {
        args.push("--resume");
    }
    if !b.join("model.safetensors").exists() {
        ok(&handtree(&args));
    }
    assert!(kills > 0, "no kill landed before the run ended");
    let same = std::fs::read(a.join("model.safetensors")).unwrap()
        == std::fs::read(b.join("model.safetensors")).unwrap();
    assert!(same, "after {kills} kills the resumed weights differ from the uninterrupted run's");
    let leftovers: Vec<_> = std::fs::read_dir(&b)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
}

/// Unmounts a tmpfs when dropped.
struct Tmpfs(std::path::PathBuf);

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

/// A run folder on a 1 MiB tmpfs fills it at its second checkpoint: a clear error naming the
/// file, exit 2, and the last good checkpoint intact (it resumes elsewhere). Needs the right to
/// mount (root, as CI runs); skipped, saying so, without it.
#[test]
fn a_full_disk_stops_the_run_naming_the_file_and_keeps_the_last_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let mnt = dir.path().join("small");
    std::fs::create_dir(&mnt).unwrap();
    let mounted = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=1m", "tmpfs", mnt.to_str().unwrap()])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !mounted {
        eprintln!("skipped: cannot mount a tmpfs here (not root?)");
        return;
    }
    let _guard = Tmpfs(mnt.clone());
    let run = mnt.join("run");
    let o = handtree(&["train", "--preset", "tiny", "--steps", STEPS, "--out", run.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.contains("No space left on device") && !err.contains("panicked"), "{err}");
    assert!(
        err.contains("checkpoint.safetensors")
            || err.contains("metrics.jsonl")
            || err.contains("model.safetensors"),
        "{err}"
    );
    // The last good checkpoint resumes on a disk with room, and no partial file is left.
    assert!(run.join("checkpoint.safetensors").is_file(), "{err}");
    assert!(
        !std::fs::read_dir(&run).unwrap().any(|e| e.unwrap().file_name().to_string_lossy().contains(".tmp"))
    );
    let moved = dir.path().join("moved");
    std::fs::create_dir(&moved).unwrap();
    for e in std::fs::read_dir(&run).unwrap() {
        let e = e.unwrap();
        if e.path().is_file() {
            std::fs::copy(e.path(), moved.join(e.file_name())).unwrap();
        }
    }
    ok(&handtree(&[
        "train",
        "--preset",
        "tiny",
        "--steps",
        STEPS,
        "--out",
        moved.to_str().unwrap(),
        "--resume",
    ]));
}

/// A dataset frame unreadable when the run reaches it: by default the run stops, naming the
/// frame (exit 2); with `data.unreadable = "skip"` the next frame takes its place and the frame
/// is counted and named at the end.
#[test]
fn an_unreadable_training_frame_stops_the_run_or_is_skipped_by_setting() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("nyu");
    let root_s = root.to_str().unwrap();
    ok(&handtree(&["synth", "--layout", "nyu", "--count", "20", "--test", "4", "--out", root_s]));
    let bad = root.join("train/depth_2_0000005.png");
    let bytes = std::fs::read(&bad).unwrap();
    std::fs::write(&bad, &bytes[..1000]).unwrap();
    let train = |out: &str, extra: &[&str]| {
        let out = dir.path().join(out);
        let mut args =
            vec!["train", "--dataset", "nyu", "--root", root_s, "--preset", "tiny", "--steps", "12"];
        args.extend(["--dedup-mm", "0", "--out", out.to_str().unwrap()]);
        args.extend(extra);
        handtree(&args)
    };
    let stopped = train("stop", &[]);
    refused(&stopped, &["depth_2_0000005.png"]);

    let skipped = train("skip", &["--set", "data.unreadable=\"skip\""]);
    ok(&skipped);
    let err = stderr(&skipped);
    assert!(
        err.contains("unreadable training frames were skipped") && err.contains("depth_2_0000005.png"),
        "{err}"
    );
    let config = std::fs::read_to_string(dir.path().join("skip/config.toml")).unwrap();
    assert!(config.contains("unreadable = \"skip\""), "{config}");
    let bad_policy = train("bad", &["--set", "data.unreadable=\"ignore\""]);
    refused(&bad_policy, &["ignore"]);
    assert!(!dir.path().join("bad").exists());
}

/// `train` restarts itself with libgomp's short spin (`GOMP_SPINCOUNT=1000`) unless the
/// environment sets the spin or the wait policy, which then stands; the precision line says
/// which spin the run trained with.
#[test]
fn training_runs_with_a_short_openmp_spin_unless_told_otherwise() {
    let dir = tempfile::tempdir().unwrap();
    let train = |name: &str, env: &[(&str, &str)]| -> String {
        let out = dir.path().join(name);
        let mut c = Command::new(env!("CARGO_BIN_EXE_handtree"));
        c.args(["train", "--preset", "tiny", "--steps", "2", "--out", out.to_str().unwrap()]);
        c.env_remove("GOMP_SPINCOUNT").env_remove("OMP_WAIT_POLICY").envs(env.iter().copied());
        let o = c.output().unwrap();
        ok(&o);
        let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
        stdout
            .lines()
            .find(|l| l.starts_with("precision: "))
            .unwrap_or_else(|| panic!("{stdout}"))
            .to_string()
    };
    assert!(train("default", &[]).contains("GOMP_SPINCOUNT=1000"));
    assert!(train("set", &[("GOMP_SPINCOUNT", "5000")]).contains("GOMP_SPINCOUNT=5000"));
    assert!(!train("passive", &[("OMP_WAIT_POLICY", "PASSIVE")]).contains("GOMP_SPINCOUNT"));
}

/// The held-out mean error (mm) of `train`'s summary line.
fn summary_error(o: &std::process::Output) -> f64 {
    let out = String::from_utf8_lossy(&o.stdout);
    let line = out.lines().rev().find(|l| l.contains("held-out mean error")).expect("a summary line");
    line.split("held-out mean error ").nth(1).unwrap().split(" mm").next().unwrap().parse().unwrap()
}

/// `train --init-from`: a run starts from another's pose network (at a learning rate too small
/// to move it, it scores what that run scored, where a fresh one scores far worse) and keeps its
/// centre network where only the jitter cap differs; on other data (another seed) it trains its
/// own. A source that does not fit is refused, naming the file, and leaves nothing behind.
#[test]
fn a_run_starts_from_another_runs_networks() {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    let a = handtree(&["train", "--preset", "tiny", "--steps", "100", "--out", &p("a")]);
    ok(&a);
    let still = ["--steps", "1", "--set", "train.lr=1e-12", "--init-from"];
    let b = handtree(&[&["train", "--preset", "tiny"][..], &still, &[&p("a"), "--out", &p("b")]].concat());
    ok(&b);
    let fresh = handtree(&["train", "--preset", "tiny", "--steps", "1", "--out", &p("fresh")]);
    ok(&fresh);
    let (ea, eb, ef) = (summary_error(&a), summary_error(&b), summary_error(&fresh));
    assert!((ea - eb).abs() < 0.02, "started from a ({ea} mm), scored {eb} mm");
    assert!(ef > ea + 10.0, "a fresh run {ef} mm, the trained one {ea} mm");
    let read = |run: &str, f: &str| std::fs::read_to_string(dir.path().join(run).join(f)).unwrap();
    assert_eq!(read("a", "centre.json"), read("b", "centre.json"));
    assert_eq!(read("a", "palm_template.json"), read("b", "palm_template.json"));
    assert!(
        String::from_utf8_lossy(&b.stdout).contains("centres (kept from"),
        "{}",
        String::from_utf8_lossy(&b.stdout)
    );
    assert!(read("b", "config.toml").contains("init_from = "), "the run says where it started");

    // The jitter cap does not change the centre network: kept; another seed's data does: trained.
    let capped = handtree(
        &[
            &["train", "--preset", "tiny", "--set", "centre.jitter_max_mm=30"][..],
            &still,
            &[&p("a"), "--out", &p("capped")],
        ]
        .concat(),
    );
    ok(&capped);
    assert!(String::from_utf8_lossy(&capped.stdout).contains("centres (kept from"));
    let seeded = handtree(
        &[&["train", "--preset", "tiny", "--seed", "9"][..], &still, &[&p("a"), "--out", &p("seeded")]]
            .concat(),
    );
    ok(&seeded);
    assert!(!String::from_utf8_lossy(&seeded.stdout).contains("kept from"));
    assert_ne!(read("a", "centre.json"), read("seeded", "centre.json"));

    // A run resumed from its checkpoint no longer needs the folder it started from.
    assert!(Command::new("cp").args(["-r", &p("a"), &p("a2")]).status().unwrap().success());
    ok(&handtree(&[&["train", "--preset", "tiny"][..], &still, &[&p("a2"), "--out", &p("d")]].concat()));
    std::fs::remove_dir_all(dir.path().join("a2")).unwrap();
    ok(&handtree(&["train", "--out", &p("d"), "--resume", "--steps", "2"]));

    // Another architecture, a folder with no weights, no folder: refused by name, nothing written.
    std::fs::create_dir(dir.path().join("empty")).unwrap();
    std::fs::copy(dir.path().join("a/palm_template.json"), dir.path().join("empty/palm_template.json"))
        .unwrap();
    for (extra, from, needle) in [
        (vec!["--set", "model.feature=24"], p("a"), "model.safetensors".to_string()),
        (vec![], p("empty"), "no trained weights".to_string()),
        (vec![], p("missing"), format!("{}: train.init_from: no such run folder", p("missing"))),
    ] {
        let out = p("refused");
        let mut args = vec!["train", "--preset", "tiny", "--steps", "1"];
        args.extend(extra.iter().copied());
        args.extend(["--init-from", &from, "--out", &out]);
        let r = handtree(&args);
        assert!(!r.status.success(), "{args:?}");
        assert!(stderr(&r).contains(&needle), "{args:?}: {}", stderr(&r));
        assert!(!dir.path().join("refused").exists(), "{args:?} left its folder");
    }
}
