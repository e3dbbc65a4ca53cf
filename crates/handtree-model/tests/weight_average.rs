//! `train.average_from`: the run's final weights are the mean of its checkpoints' weights from
//! that step on; a run stopped and resumed (`train --resume --steps`) averages exactly as one
//! that ran through; the start of the average cannot move among the steps already taken, nor lie
//! beyond the run (the command line refuses it before anything is written: tests/train.rs of
//! the binary).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use handtree_model::config::{Preset, RunConfig};
use handtree_model::train::{Silent, amend_run, train};
use handtree_model::weight_average::WeightAverage;
use handtree_model::{DataConfig, Device};
use tch::Tensor;

/// The tiny preset on 64 cycled synthetic frames: 30 steps, the rate dropped at 20, checkpoints
/// every 10, the weights averaged from step 10 (the checkpoints at 10, 20 and 30).
fn config(steps: usize) -> RunConfig {
    let mut c = RunConfig::preset(Preset::Tiny);
    (c.train.steps, c.train.lr_steps, c.train.checkpoint_every, c.train.eval_every, c.train.average_from) =
        (steps, vec![20], 10, 10, 10);
    if let DataConfig::Synth { repeat, .. } = &mut c.data {
        *repeat = 64;
    }
    c
}

fn read(path: &Path, prefix: &str) -> HashMap<String, Tensor> {
    Tensor::read_safetensors(path)
        .unwrap()
        .into_iter()
        .filter_map(|(n, t)| n.strip_prefix(prefix).map(|n| (n.to_string(), t)))
        .collect()
}

#[test]
fn the_final_weights_are_the_mean_of_the_checkpoints_and_a_resumed_run_averages_the_same() {
    let dir = tempfile::tempdir().unwrap();
    let (whole, split) = (dir.path().join("whole"), dir.path().join("split"));
    let s = train(&whole, &config(30), false, Device::Cpu, &mut Silent).unwrap();
    assert_eq!((s.steps, s.averaged), (30, 3));

    // The same run in three sessions, its checkpoint's own weights kept after each.
    let mut snapshots = Vec::new();
    for (session, steps) in [10usize, 20, 30].into_iter().enumerate() {
        if session == 0 {
            train(&split, &config(10), false, Device::Cpu, &mut Silent).unwrap();
        } else {
            // The drop at 20 kept where the whole run has it: at the end of the second session it
            // is still ahead, and would otherwise keep its fraction of the longer run.
            let changes = amend_run(&split, Some(steps), None, &["train.lr_steps=[20]".into()]).unwrap();
            assert_eq!(changes.len(), 1, "{changes:?}");
            let r = train(&split, &config(steps), true, Device::Cpu, &mut Silent).unwrap();
            assert_eq!((r.steps, r.averaged), (steps, session + 1));
        }
        let kept = dir.path().join(format!("checkpoint-{steps}.safetensors"));
        std::fs::copy(split.join("checkpoint.safetensors"), &kept).unwrap();
        snapshots.push(read(&kept, "model."));
    }
    // The same mean from the kept checkpoints, as for a run that did not average.
    let kept: Vec<PathBuf> =
        [10, 20, 30].iter().map(|s| dir.path().join(format!("checkpoint-{s}.safetensors"))).collect();
    let offline =
        WeightAverage::of_checkpoints(&kept.iter().map(PathBuf::as_path).collect::<Vec<_>>()).unwrap();
    assert_eq!(offline.count, 3);
    let (a, b) = (read(&whole.join("model.safetensors"), ""), read(&split.join("model.safetensors"), ""));
    assert_eq!(a.len(), snapshots[2].len());
    let mut moved = 0.0f64;
    for (name, t) in &a {
        assert!(t.equal(&b[name]), "{name}: the resumed run's average differs from the whole run's");
        let o = &offline.mean.iter().find(|(n, _)| n == name).unwrap().1;
        assert!(t.equal(o), "{name}: the kept checkpoints' mean differs from the run's");
        let mean = (&snapshots[0][name] + &snapshots[1][name] + &snapshots[2][name]) / 3.0;
        let off = (t - &mean).abs().max().double_value(&[]);
        let scale = mean.abs().max().double_value(&[]).max(1e-3);
        assert!(off <= 1e-5 * scale, "{name}: {off} from the mean of the three checkpoints");
        moved += (t - &snapshots[2][name]).abs().sum(tch::Kind::Double).double_value(&[]);
    }
    assert!(moved > 0.0, "the average equals the last step's weights: nothing was averaged");

    // The average began at step 10: it cannot move now that 30 steps are taken.
    let e = amend_run(&split, Some(40), None, &["train.average_from=20".into()]).unwrap_err().to_string();
    assert!(e.contains("weight average") && e.contains("checkpoint.safetensors"), "{e}");
    // A file that is not a checkpoint is named.
    let not_one = whole.join("palm_template.json");
    let e = WeightAverage::of_checkpoints(&[kept[0].as_path(), not_one.as_path()]).err().unwrap();
    assert!(e.to_string().contains("palm_template.json"), "{e}");
}

#[test]
fn an_average_ahead_moves_with_the_end_and_one_beyond_the_run_is_refused() {
    let mut t = config(30).train;
    // Ahead of the steps taken (5), the average's start keeps its third of the run, as the drop
    // keeps its two thirds; once passed it stays.
    t.move_end(5, 60);
    assert_eq!((t.steps, t.average_from, t.lr_steps.clone()), (60, 20, vec![40]));
    t.move_end(25, 90);
    assert_eq!((t.steps, t.average_from, t.lr_steps.clone()), (90, 20, vec![60]));
    t.set_steps(30);
    assert_eq!((t.steps, t.average_from), (30, 7));

    let mut c = config(30);
    c.train.average_from = 31;
    let e = c.validate().unwrap_err().to_string();
    assert!(e.contains("average_from 31") && e.contains("30 steps"), "{e}");

    // Left out of files at its default, so runs from before the setting read as they were.
    let text = RunConfig::preset(Preset::Cpu).to_toml();
    assert!(!text.contains("average_from"), "{text}");
    let back = RunConfig::from_toml(&config(30).to_toml(), "x.toml").unwrap();
    assert_eq!(back.train.average_from, 10);
}
