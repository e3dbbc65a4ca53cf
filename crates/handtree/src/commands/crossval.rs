//! `handtree crossval`: MSRA 2015's protocol, leave one subject out: per subject present, a run
//! trained on the other subjects (`<out>/P<k>/`) and scored on that subject's frames through the
//! user's path (the run's depth-only centres); `crossval.json` with every fold and the mean
//! error over all frames of all folds (as the field reports MSRA), the pooled report
//! (success-rate plot, per-joint chart) and each fold's result file in the field's format.
//! Resumable per fold, like the ablation: finished folds are kept, interrupted ones continue.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use handtree_core::{Dataset, write_atomic};
use handtree_data::MsraSet;
use handtree_eval::{Evaluation, JointErrors, MethodScore, PoseTable, default_thresholds};
use handtree_model::config::{Preset, Variant};
use handtree_model::held_out::{held_out, score_as_predicted};
use handtree_model::run_dir::RunDir;
use handtree_model::train::train;
use handtree_model::{DataConfig, RunConfig};

use crate::commands::device::DeviceArg;
use crate::commands::train::{Progress, preset_arg, variant_arg};

/// Arguments of `handtree crossval`.
#[derive(Args, Debug)]
pub struct CrossvalArgs {
    /// The dataset (MSRA 2015 is the one whose protocol is leave-one-subject-out).
    #[arg(long)]
    dataset: Dataset,
    /// The dataset's root folder (P0..P8).
    #[arg(long)]
    root: PathBuf,
    /// Preset every fold trains.
    #[arg(long, default_value = "cpu", value_parser = preset_arg())]
    preset: Preset,
    /// Variant every fold trains.
    #[arg(long, default_value = "full", value_parser = variant_arg())]
    variant: Variant,
    /// Steps per fold (default: the preset's).
    #[arg(long)]
    steps: Option<usize>,
    /// Seed of every fold (default: the preset's).
    #[arg(long)]
    seed: Option<u64>,
    /// The crop cube's edge (mm; the field crops MSRA with 200).
    #[arg(long)]
    cube: Option<f64>,
    /// The paper's redundancy removal on each fold's training frames (mm; 0: off).
    #[arg(long, default_value_t = 10.0)]
    dedup_mm: f64,
    /// Folder of the study: one run folder per fold, crossval.json, report/.
    #[arg(long)]
    out: PathBuf,
    /// Device.
    #[command(flatten)]
    device: DeviceArg,
}

/// One fold's outcome.
#[derive(serde::Serialize)]
struct Fold {
    /// The subject held out.
    test_subject: usize,
    /// Its frames, all scored.
    frames: usize,
    /// Mean 3D error over its frames and joints (mm).
    mean_error_mm: f64,
    /// The fold's run folder.
    run: PathBuf,
    /// The fold's predictions in the field's format (uvd, 21 MSRA joints per line).
    result_file: PathBuf,
}

/// Runs `handtree crossval`.
pub fn run(args: CrossvalArgs) -> Result<()> {
    if args.dataset != Dataset::Msra {
        bail!(
            "crossval runs MSRA's leave-one-subject-out protocol: --dataset msra (NYU and ICVL have fixed splits: use train and test)"
        );
    }
    if !(args.dedup_mm.is_finite() && args.dedup_mm >= 0.0) || args.steps == Some(0) {
        bail!("--dedup-mm must be 0 or positive and --steps at least 1");
    }
    let device = args.device.device()?;
    // The subjects present, checked (and every label file read) before anything is written.
    let all = MsraSet::open(&args.root)?;
    let mut subjects: Vec<usize> = all.frames.iter().map(|f| f.subject).collect();
    subjects.dedup();
    if subjects.len() < 2 {
        bail!(
            "{}: leave-one-subject-out needs at least 2 subjects, found {}",
            args.root.display(),
            subjects.len()
        );
    }
    // The protocol's checks of the folder (e.g. a subject folder without frames), once.
    handtree_data::dataset_root::check_subject(&args.root, &all, Some(subjects[0]))?;
    let mut base = RunConfig::preset(args.preset).with_variant(args.variant)?;
    if let Some(s) = args.steps {
        base.train.steps = s;
        base.train.lr_steps = base.train.lr_steps.iter().map(|&x| x.min(s * 3 / 4)).collect();
    }
    if let Some(s) = args.seed {
        base.train.seed = s;
    }
    base.model.joints = Dataset::Msra.label_layout();
    if let Some(cube) = args.cube {
        base.model.cube_mm = cube;
    }
    let configs: Vec<(usize, RunConfig)> = subjects
        .iter()
        .map(|&k| {
            let mut c = base.clone();
            c.data = DataConfig::Dataset {
                dataset: Dataset::Msra,
                root: args.root.clone(),
                test_subject: Some(k),
                dedup_mm: args.dedup_mm,
                unreadable: Default::default(),
            };
            c.validate().map(|()| (k, c))
        })
        .collect::<Result<_, _>>()?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("{}: cannot create", args.out.display()))?;
    let camera = Dataset::Msra.camera();
    let (mut folds, mut pooled) = (Vec::new(), Vec::new());
    for (k, config) in configs {
        let dir = args.out.join(format!("P{k}"));
        let run = RunDir::new(&dir);
        if run.model().is_file() {
            println!("fold P{k}: trained earlier, kept");
        } else {
            let resume = run.checkpoint().is_file();
            println!("fold P{k}: training on the other subjects{}", if resume { " (resuming)" } else { "" });
            train(&dir, &config, resume, device, &mut Progress::new())?;
        }
        let model = args.device.load(&dir)?;
        let set = held_out(&model, usize::MAX, &model.localiser())?;
        let scores = score_as_predicted(&model, &set)?;
        let result_file = dir.join("result_uvd.txt");
        let uvd: Vec<[f64; 3]> = scores.predicted.iter().flatten().map(|&p| camera.xyz_to_uvd(p)).collect();
        PoseTable::new(model.joint_count(), uvd).write(&result_file)?;
        println!("fold P{k}: {} frames, {:.2} mm", set.len(), scores.mean_mm);
        pooled.extend((0..scores.errors.frames()).flat_map(|f| scores.errors.frame(f).to_vec()));
        folds.push(Fold {
            test_subject: k,
            frames: set.len(),
            mean_error_mm: scores.mean_mm,
            run: dir,
            result_file,
        });
    }
    let joints = Dataset::Msra.eval_layout().len();
    let errors = JointErrors::from_mm(joints, pooled);
    let frames = errors.frames();
    let name = format!("{} (leave one subject out)", base.name);
    let method = MethodScore::from_errors(&name, &args.out, &errors, &default_thresholds());
    let mean = method.mean_error_mm;
    let evaluation =
        Evaluation::from_scores("msra", Dataset::Msra.eval_layout(), &args.out.join("P*/"), vec![method]);
    evaluation.write_report(&args.out.join("report"))?;
    let json = serde_json::json!({
        "dataset": "msra",
        "protocol": "leave one subject out",
        "config": base.name,
        "folds": folds,
        "frames": frames,
        "mean_error_mm": mean,
    });
    write_atomic(&args.out.join("crossval.json"), serde_json::to_string_pretty(&json)?.as_bytes())?;
    println!(
        "{} folds, {frames} frames: mean error {mean:.2} mm; wrote {}/crossval.json and report/",
        folds.len(),
        args.out.display()
    );
    Ok(())
}
