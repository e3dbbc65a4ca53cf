//! The depth path's re-centred crops (`model.recentre`): each more crop is centred at the palm
//! centre of the joints the last crop gave, and the prediction is the mean of every crop's
//! joints, on `predict`'s path and `live`'s alike; a centres file's centres are used as given.

mod common;

use std::path::Path;

use common::{handtree, ok};
use handtree_core::{CameraIntrinsics, Dataset, DepthImage};
use handtree_model::Device;
use handtree_model::inference::Predictor;
use handtree_model::localiser::Localiser;
use handtree_model::model::Engine;

/// `run`'s files in `to`, its configuration's `[model]` table given `setting` (`key = value`).
fn with_model_setting(run: &Path, to: &Path, setting: &str) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(run).unwrap() {
        let entry = entry.unwrap();
        if entry.file_type().unwrap().is_file() {
            std::fs::copy(entry.path(), to.join(entry.file_name())).unwrap();
        }
    }
    let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
    let edited = config.replacen("[model]\n", &format!("[model]\n{setting}\n"), 1);
    assert_ne!(edited, config);
    std::fs::write(to.join("config.toml"), edited).unwrap();
}

/// `handtree train` of the tiny preset for 2 steps into `out`, given `setting` (`--set`).
fn train_with(out: &Path, setting: &str) -> std::process::Output {
    handtree(&["train", "--preset", "tiny", "--steps", "2", "--set", setting, "--out", out.to_str().unwrap()])
}

/// The first `n` test frames `synth` wrote in `frames`.
fn test_frames(frames: &Path, n: usize) -> Vec<DepthImage> {
    (1..=n)
        .map(|i| {
            handtree_data::read_depth(Dataset::Synth, &frames.join(format!("test/depth_1_{i:07}.png")))
                .unwrap()
        })
        .collect()
}

/// The depth path's centres of `depths` (camera mm), as `localiser` gives them with no labels.
fn depth_centres(
    localiser: &Localiser<'_>,
    depths: &[&DepthImage],
    camera: &CameraIntrinsics,
) -> Vec<[f64; 3]> {
    let unlabelled: &[[f64; 3]] = &[];
    let pairs: Vec<(&DepthImage, &[[f64; 3]])> = depths.iter().map(|d| (*d, unlabelled)).collect();
    localiser.centres(0, &pairs, camera).unwrap()
}

fn mean(a: &[[f64; 3]], b: &[[f64; 3]]) -> Vec<[f64; 3]> {
    a.iter().zip(b).map(|(p, q)| [0, 1, 2].map(|k| (p[k] + q[k]) / 2.0)).collect()
}

/// Equal to 1e-4 mm: a batch of crops and one crop at a time differ in the last digits.
fn assert_close(a: &[[f64; 3]], b: &[[f64; 3]], what: &str) {
    for (p, q) in a.iter().zip(b) {
        assert!((0..3).all(|k| (p[k] - q[k]).abs() < 1e-4), "{what}: {p:?} vs {q:?}");
    }
}

#[test]
fn recentred_crops_average_the_palm_centred_crop_with_the_first() {
    let dir = tempfile::tempdir().unwrap();
    let (frames, run, twice) = (dir.path().join("frames"), dir.path().join("run"), dir.path().join("twice"));
    let s = |p: &Path| p.to_str().unwrap().to_string();
    ok(&handtree(&["synth", "--count", "0", "--test", "3", "--seed", "4", "--out", &s(&frames)]));
    ok(&handtree(&["train", "--preset", "tiny", "--steps", "10", "--out", &s(&run)]));
    let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(config.contains("recentre = 0"), "the presets crop once: {config}");
    let plain = config.replacen("recentre = 0\n", "", 1);
    std::fs::write(run.join("config.toml"), &plain).unwrap();
    with_model_setting(&run, &twice, "recentre = 1");

    let load = |dir: &Path| Predictor::load(dir, Device::Cpu, Engine::Libtorch).unwrap();
    let (once, recentred) = (load(&run), load(&twice));
    assert_eq!(once.model().config.model.recentre, 0, "a file without the key crops once");
    let camera = Dataset::Synth.camera();
    let hand = once.model().config.model.joints.hand();
    let depths = test_frames(&frames, 3);
    let refs: Vec<&DepthImage> = depths.iter().collect();
    let centres = depth_centres(&Localiser::depth(once.model().centre.as_ref()), &refs, &camera);

    let got = recentred
        .predict_frames(0, &refs, &camera, &Localiser::depth(recentred.model().centre.as_ref()))
        .unwrap();
    let mut moved = 0;
    for ((depth, &c), p) in refs.iter().zip(&centres).zip(&got) {
        let first = once.predict_at(depth, &camera, c).unwrap();
        let at = hand.palm_centre(&first.joints);
        let second = once.predict_at(depth, &camera, at).unwrap();
        let expected = mean(&first.joints, &second.joints);
        assert_close(&p.joints, &expected, "predict");
        assert_close(&[p.crop.transform().centre()], &[at], "the crop returned is the last one");
        // live's path: the same.
        assert_close(&recentred.predict_at(depth, &camera, c).unwrap().joints, &expected, "live");
        moved += usize::from(first.joints != expected);
    }
    assert!(moved > 0, "the second crop changed no prediction");

    // A centres file's centres are the crops' centres: one crop, as given.
    let file = Localiser::file(centres.iter().map(|&c| Some(c)).collect());
    let given = recentred.predict_frames(0, &refs, &camera, &file).unwrap();
    for ((depth, &c), p) in refs.iter().zip(&centres).zip(&given) {
        assert_close(&p.joints, &once.predict_at(depth, &camera, c).unwrap().joints, "file");
    }

    // `--recentre N` overrides the run's setting: the plain run told 1 predicts as the run set to 1.
    let inputs: Vec<String> = (1..=3).map(|i| s(&frames.join(format!("test/depth_1_{i:07}.png")))).collect();
    let predicted = |run: &Path, extra: &[&str], out: &str| {
        let out = dir.path().join(out);
        let mut args = vec!["predict", "--model", run.to_str().unwrap(), "--dataset", "synth", "--out"];
        let out_s = s(&out);
        args.push(&out_s);
        args.extend_from_slice(extra);
        args.push("--input");
        args.extend(inputs.iter().map(String::as_str));
        ok(&handtree(&args));
        std::fs::read_to_string(out.join("predictions_uvd.txt")).unwrap()
    };
    let told = predicted(&run, &["--recentre", "1"], "told");
    assert_eq!(told, predicted(&twice, &[], "set"));
    assert_ne!(told, predicted(&twice, &["--recentre", "0"], "told-once"));

    // Out of range: refused by name, exit 2, nothing written.
    let refused = dir.path().join("refused");
    let o = handtree(&[
        "predict",
        "--model",
        &s(&run),
        "--recentre",
        "9",
        "--out",
        &s(&refused),
        "--input",
        &inputs[0],
    ]);
    common::refused(&o, &["--recentre"]);
    let o = train_with(&refused, "model.recentre=9");
    common::refused(&o, &["model.recentre 9 out of range"]);
    assert!(!refused.exists(), "nothing written");
}

/// Test-time turns (`model.turns_deg`): each re-centred crop is read again turned by each, and
/// the pose is the mean of every view's joints, each view's brought back to the camera through
/// its own crop; `--turns` overrides the run's setting, and bad turns are refused by name.
#[test]
fn turned_views_of_each_recentred_crop_join_the_mean() {
    let dir = tempfile::tempdir().unwrap();
    let (frames, run, turned) =
        (dir.path().join("frames"), dir.path().join("run"), dir.path().join("turned"));
    let s = |p: &Path| p.to_str().unwrap().to_string();
    ok(&handtree(&["synth", "--count", "0", "--test", "2", "--seed", "6", "--out", &s(&frames)]));
    ok(&handtree(&[
        "train",
        "--preset",
        "tiny",
        "--steps",
        "10",
        "--set",
        "model.recentre=1",
        "--out",
        &s(&run),
    ]));
    let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(!config.contains("turns_deg"), "the presets turn nothing: {config}");
    with_model_setting(&run, &turned, "turns_deg = [-25.0, 15.0]");

    let load = |dir: &Path| Predictor::load(dir, Device::Cpu, Engine::Libtorch).unwrap();
    let (plain, views) = (load(&run), load(&turned));
    assert_eq!(views.model().config.model.turns_deg, [-25.0, 15.0]);
    let model = plain.model();
    let camera = Dataset::Synth.camera();
    let hand = model.config.model.joints.hand();
    let depths = test_frames(&frames, 2);
    let refs: Vec<&DepthImage> = depths.iter().collect();
    let localiser = Localiser::depth(model.centre.as_ref());
    let got = views.predict_frames(0, &refs, &camera, &localiser).unwrap();
    let unturned = plain.predict_frames(0, &refs, &camera, &localiser).unwrap();
    let centres = depth_centres(&localiser, &refs, &camera);
    for (((depth, &c), p), u) in refs.iter().zip(&centres).zip(&got).zip(&unturned) {
        // The first crop, then the palm-centred crop as it is and turned by each angle.
        let first = handtree_model::inference::crop_at(model, depth, &camera, c).unwrap();
        let first = model.predict_crops(&[&first]).remove(0);
        let at = hand.palm_centre(&first);
        let crops: Vec<_> = [0.0f64, -25.0, 15.0]
            .iter()
            .map(|d| {
                handtree_model::inference::crop_turned(model, depth, &camera, at, d.to_radians()).unwrap()
            })
            .collect();
        let radians = [0.0f64, -25.0, 15.0].map(|d: f64| d.to_radians());
        let once = handtree_model::inference::crop_views(model, depth, &camera, at, &radians).unwrap();
        assert_eq!(once, crops, "the views of one fill and one arm search are the crops made apart");
        let rolls: Vec<f64> = crops.iter().map(|c| c.transform().roll()).collect();
        let turned_by = |k: usize| rolls[k] - rolls[0];
        let pixel_turn = |d: f64| crops[0].transform().roll_for_pixel_turn(d.to_radians());
        assert!(
            (turned_by(1) - pixel_turn(-25.0)).abs() < 1e-9 && (turned_by(2) - pixel_turn(15.0)).abs() < 1e-9
        );
        let posed = model.predict_crops(&crops.iter().collect::<Vec<_>>());
        let expected: Vec<[f64; 3]> = (0..first.len())
            .map(|j| [0, 1, 2].map(|a| (first[j][a] + posed.iter().map(|v| v[j][a]).sum::<f64>()) / 4.0))
            .collect();
        assert_close(&p.joints, &expected, "predict");
        assert_close(&views.predict_at(depth, &camera, c).unwrap().joints, &expected, "live");
        assert_eq!(p.crop.transform().roll(), rolls[0], "the crop returned is the unturned one");
        assert_ne!(p.joints, u.joints, "the turns changed nothing");
    }

    // `--turns` overrides the run's setting; `none` turns nothing.
    let input = s(&frames.join("test/depth_1_0000001.png"));
    let predicted = |run: &Path, extra: &[&str], out: &str| {
        let out = s(&dir.path().join(out));
        let mut args = vec!["predict", "--model", run.to_str().unwrap(), "--dataset", "synth", "--out", &out];
        args.extend_from_slice(extra);
        args.extend(["--input", &input]);
        ok(&handtree(&args));
        std::fs::read_to_string(Path::new(&out).join("predictions_uvd.txt")).unwrap()
    };
    let told = predicted(&run, &["--turns", "-25,15"], "told");
    assert_eq!(told, predicted(&turned, &[], "set"));
    assert_eq!(predicted(&turned, &["--turns", "none"], "none"), predicted(&run, &[], "plain"));

    // Bad turns: refused by name, exit 2, nothing written.
    let refused = dir.path().join("refused");
    for (turns, needle) in [
        ("0", "turn 0 degrees out of range"),
        ("-10,95", "turn 95 degrees out of range"),
        ("10,ten", "\"ten\" is not a number of degrees"),
    ] {
        let o = handtree(&[
            "predict",
            "--model",
            &s(&run),
            "--turns",
            turns,
            "--out",
            &s(&refused),
            "--input",
            &input,
        ]);
        common::refused(&o, &["--turns", needle]);
    }
    let o = train_with(&refused, "model.turns_deg=[5, 0]");
    common::refused(&o, &["model.turns_deg: turn 0 degrees out of range"]);
    assert!(!refused.exists(), "nothing written");
}
