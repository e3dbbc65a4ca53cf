//! The ablation command on the `tiny` preset: every method is trained into its own run, the
//! table is written, and a rerun with the same seed gives the same numbers (from the finished
//! runs it keeps, and from scratch).

mod common;

use common::{handtree, ok};

fn table(dir: &std::path::Path) -> Vec<(String, f64)> {
    let rows: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("ablation.json")).unwrap()).unwrap();
    rows.as_array()
        .unwrap()
        .iter()
        .map(|r| (r["method"].as_str().unwrap().to_string(), r["mean_error_mm"].as_f64().unwrap()))
        .collect()
}

#[test]
fn ablation_trains_each_method_and_reproduces_its_table() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let args = |out: &std::path::Path| {
        vec![
            "ablation".to_string(),
            "--preset".into(),
            "tiny".into(),
            "--budget".into(),
            "0.04".into(),
            "--frames".into(),
            "24".into(),
            // No time cap: under load (a CI beside other builds) a method that also trains the
            // centre network overran three times its planned minutes and stopped early.
            "--set".into(),
            "train.minutes=0".into(),
            "--methods".into(),
            "m1_local,m4_fusion,single_channel".into(),
            "--out".into(),
            out.display().to_string(),
        ]
    };
    let run = |out: &std::path::Path| {
        let a = args(out);
        ok(&handtree(&a.iter().map(String::as_str).collect::<Vec<_>>()));
    };
    run(&a);
    let first = table(&a);
    assert_eq!(
        first.iter().map(|r| r.0.as_str()).collect::<Vec<_>>(),
        ["m1_local", "m4_fusion", "single_channel"]
    );
    // Each method has its own trained run; no two share results.
    for (m, _) in &first {
        assert!(a.join(m).join("model.safetensors").is_file(), "{m}");
    }
    assert!(first[0].1 != first[1].1 && first[1].1 != first[2].1);
    for f in ["ablation.md", "report/success_max.png", "report/per_joint.png", "report/palm_joints.png"] {
        assert!(a.join(f).is_file(), "{f}");
    }
    // Resumed from the kept runs, and again from scratch elsewhere: the same numbers.
    run(&a);
    assert_eq!(table(&a), first);
    run(&b);
    assert_eq!(table(&b), first);
    // Another seed at the same steps, on a finite training set: its own networks, scored on the
    // same held-out frames.
    let c = dir.path().join("c");
    let mut again = args(&c);
    let methods = again.len() - 3;
    again[methods] = "m1_local".into();
    let steps: Vec<u64> = steps_of(&a);
    again.extend(["--seed".into(), "2".into(), "--steps".into(), steps[0].to_string()]);
    again.extend(["--train-frames".into(), "64".into(), "--set".into(), "model.dropout=0.25".into()]);
    ok(&handtree(&again.iter().map(String::as_str).collect::<Vec<_>>()));
    assert_eq!(steps_of(&c), [steps[0]]);
    let other = table(&c);
    assert_eq!(other[0].0, "m1_local");
    assert!(other[0].1 != first[0].1);
    let config = std::fs::read_to_string(c.join("m1_local/config.toml")).unwrap();
    assert!(config.contains("repeat = 64") && config.contains("seed = 2"), "{config}");
    assert!(config.contains("dropout = 0.25"), "{config}");
    let rows: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(c.join("ablation.json")).unwrap()).unwrap();
    assert_eq!(rows[0]["settings"], serde_json::json!(["train.minutes=0", "model.dropout=0.25"]));
}

/// The command: the cross-subject protocol is recorded in every row, method 6 trains
/// (on its own, method 7 absent), and its held-out hands are not the standard protocol's.
#[test]
fn the_protocol_is_recorded_and_changes_the_held_out_hands() {
    let dir = tempfile::tempdir().unwrap();
    let study = |protocol: &str, out: &std::path::Path| {
        let args =
            ["ablation", "--protocol", protocol, "--preset", "tiny", "--steps", "20", "--frames", "24"];
        ok(&handtree(
            &[&args[..], &["--methods", "m4_fusion,m6_aug", "--out", out.to_str().unwrap()]].concat(),
        ));
        let rows: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("ablation.json")).unwrap()).unwrap();
        rows.as_array().unwrap().clone()
    };
    let cross = study("cross-subject", &dir.path().join("x"));
    let methods: Vec<&str> = cross.iter().map(|r| r["method"].as_str().unwrap()).collect();
    assert_eq!(methods, ["m4_fusion", "m6_aug"]);
    assert!(cross.iter().all(|r| r["protocol"] == "cross-subject"));
    let config = std::fs::read_to_string(dir.path().join("x/m4_fusion/config.toml")).unwrap();
    assert!(config.contains("protocol = \"cross-subject\""), "{config}");
    let standard = study("standard", &dir.path().join("s"));
    assert!(standard.iter().all(|r| r["protocol"] == "standard"));
    assert_ne!(cross[0]["mean_error_mm"], standard[0]["mean_error_mm"]);
}

fn steps_of(dir: &std::path::Path) -> Vec<u64> {
    let rows: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("ablation.json")).unwrap()).unwrap();
    rows.as_array().unwrap().iter().map(|r| r["steps"].as_u64().unwrap()).collect()
}

#[test]
fn bad_arguments_are_refused_before_anything_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("study");
    let o = out.to_str().unwrap();
    for (args, needle) in [
        (vec!["--methods", "m9_magic"], "m9_magic"),
        (vec!["--budget", "0"], "--budget"),
        (vec!["--budget", "NaN"], "--budget"),
        (vec!["--train-frames", "0"], "--train-frames"),
        (vec!["--steps", "0"], "--steps"),
        (vec!["--frames", "0"], "--frames"),
        (vec!["--preset", "huge"], "huge"),
        (vec!["--protocol", "nyu"], "nyu"),
        (vec!["--set", "loss.nothing=1"], "loss.nothing"),
    ] {
        let mut a = vec!["ablation", "--out", o];
        if !args.contains(&"--preset") {
            a.extend(["--preset", "tiny"]);
        }
        a.extend(args);
        let r = handtree(&a);
        assert_eq!(r.status.code(), Some(2), "{a:?}");
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(err.contains(needle), "{a:?}: {err}");
        assert!(!out.exists(), "{a:?} wrote {}", out.display());
    }
}
