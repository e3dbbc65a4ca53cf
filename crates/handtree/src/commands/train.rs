//! `handtree train`: trains a preset (and variant), or a TOML configuration, into a run folder.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Args;
use clap::builder::{PossibleValuesParser, TypedValueParser};
use handtree_core::{Dataset, JointLayout};
use handtree_model::config::{DataConfig, Preset, Variant};
use handtree_model::data_parallel::{DataParallel, WorldEnv};
use handtree_model::loss::LossValues;
use handtree_model::run_dir::CentreReport;
use handtree_model::train::{Observer, Silent, amend_run, train_parallel};
use handtree_model::{Precision, RunConfig};
use indicatif::{ProgressBar, ProgressStyle};

use crate::commands::device::DeviceArg;
use crate::commands::launch;

/// Arguments of `handtree train`.
#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Preset: `cpu` (minutes on a laptop), `paper` (S = 192, FC 1024; for a GPU), `tiny` (tests).
    #[arg(long, default_value = "cpu", value_parser = preset_arg())]
    pub preset: Preset,
    /// The paper's ablation methods and baselines.
    #[arg(long, default_value = "full", value_parser = variant_arg())]
    pub variant: Variant,
    /// A TOML configuration (instead of --preset/--variant); see a run's config.toml.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The run folder (config, checkpoints, metrics, weights).
    #[arg(long)]
    pub out: PathBuf,
    /// Continue the run in --out from its last checkpoint, with the configuration in its folder:
    /// only --steps, --minutes and a --set of its schedule (train.lr_steps, eval_every,
    /// checkpoint_every) change it; a finished run trains on to a larger --steps.
    #[arg(long)]
    pub resume: bool,
    /// Override the number of steps (the learning-rate drops keep their fractions of the run;
    /// with --resume, those already passed stay where they were).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Stop after this many minutes (a checkpoint is written); with --resume, the whole run's
    /// budget, earlier sessions included.
    #[arg(long)]
    pub minutes: Option<f64>,
    /// Override the seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Override the batch size.
    #[arg(long)]
    pub batch: Option<usize>,
    /// The synthetic hands trained on: `hand-only` (the hand alone, the presets' default) or
    /// `realistic` (scenes as a depth camera sees them: a right hand with its arm, a body,
    /// planes, objects, a second hand, the views of use).
    #[arg(long, value_enum, conflicts_with = "dataset")]
    pub scene: Option<crate::commands::synth::SceneChoice>,
    /// Train on a dataset in its distributed folder layout under --root (docs/datasets.md)
    /// instead of the synthetic stream; validation uses its test split.
    #[arg(long, requires = "root")]
    pub dataset: Option<Dataset>,
    /// The dataset's root folder (NYU: holds train/ and test/; ICVL: Training/ and Testing/;
    /// MSRA: P0..P8).
    #[arg(long, requires = "dataset")]
    pub root: Option<PathBuf>,
    /// MSRA: the subject held out for testing (0-8).
    #[arg(long)]
    pub test_subject: Option<usize>,
    /// The joints the run learns and predicts (default: the dataset's labels: nyu36, icvl16,
    /// msra21; canonical21 for synthetic hands, which can be labelled in any layout:
    /// union24 writes every dataset's result files).
    #[arg(long, value_parser = layout_arg())]
    pub joints: Option<JointLayout>,
    /// The paper's redundancy removal on the training frames: frames within this many mm
    /// (largest joint distance) of a kept one are dropped (0: off).
    #[arg(long, default_value_t = 10.0)]
    pub dedup_mm: f64,
    /// Override the crop cube's edge (mm).
    #[arg(long)]
    pub cube: Option<f64>,
    /// The pose network's training arithmetic: `auto` (bf16 where this CPU has AVX512-BF16 or
    /// AMX, else fp32; the preset's default), `fp32`, or `bf16` (fp32 master weights). The run
    /// folder records what was used.
    #[arg(long, value_parser = precision_arg())]
    pub precision: Option<Precision>,
    /// Data parallelism on this machine: start N ranks (processes) that share every batch
    /// (`--batch` stays the global batch, so N ranks take the steps of one process) and the
    /// cores; the gradients are all-reduced by libtorch's c10d (Gloo on the CPU; NCCL on CUDA,
    /// one GPU per rank). Across machines, start the binary once per process with torchrun's
    /// environment instead (docs/training.md).
    #[arg(long)]
    pub nproc: Option<usize>,
    /// Data parallelism: seconds a rank waits in a collective before it gives up, so that a rank
    /// that dies or hangs stops the others within it.
    #[arg(long, default_value_t = 300.0)]
    pub dist_timeout: f64,
    /// Start from a trained run or a shipped model (fine-tuning; `train.init_from`): its pose
    /// network's weights and palm template, with this run's schedule, and its centre network
    /// where it was trained on the same data, seed and centre settings (else stage 1 trains
    /// one). The architecture and joints must be the run's.
    #[arg(long, value_name = "RUN")]
    pub init_from: Option<PathBuf>,
    /// Any other setting, as `KEY=VALUE` with KEY a dotted path of config.toml
    /// (`--set augment.palm_stretch=each_axis --set loss.appearance=0.01`); applied last.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Device.
    #[command(flatten)]
    pub device: DeviceArg,
}

impl TrainArgs {
    /// The configuration these arguments describe.
    pub fn config(&self) -> Result<RunConfig> {
        let mut c = match &self.config {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("{}: cannot read", path.display()))?;
                RunConfig::from_toml(&text, &path.display().to_string())?
            }
            None => RunConfig::preset(self.preset).with_variant(self.variant)?,
        };
        if let Some(s) = self.steps {
            c.train.set_steps(s);
        }
        if let Some(m) = self.minutes {
            c.train.minutes = m;
        }
        if let Some(s) = self.seed {
            c.train.seed = s;
        }
        if let Some(b) = self.batch {
            c.train.batch = b;
        }
        if !(self.dedup_mm.is_finite() && self.dedup_mm >= 0.0) {
            anyhow::bail!("--dedup-mm must be 0 (off) or positive");
        }
        if let (Some(dataset), Some(root)) = (self.dataset, &self.root) {
            if self.test_subject.is_some() && dataset != Dataset::Msra {
                anyhow::bail!("--test-subject applies to MSRA's leave-one-subject-out protocol only");
            }
            c.data = DataConfig::Dataset {
                dataset,
                root: root.clone(),
                test_subject: self.test_subject,
                dedup_mm: self.dedup_mm,
                unreadable: Default::default(),
            };
            c.model.joints = dataset.label_layout();
        }
        if let (Some(scene), DataConfig::Synth { synth, .. }) = (self.scene, &mut c.data) {
            *synth = scene.config();
        }
        if let Some(j) = self.joints {
            c.model.joints = j;
        }
        if let Some(cube) = self.cube {
            c.model.cube_mm = cube;
        }
        if let Some(p) = self.precision {
            c.train.precision = p;
        }
        if let Some(from) = &self.init_from {
            c.train.init_from = Some(from.clone());
        }
        // On resume the settings change the run's own configuration (`amend_run`, which checks
        // them against it), not this one: a step beyond this one's end may lie within the run's.
        let c = if self.resume { c } else { c.with_overrides(&self.sets)? };
        c.validate()?;
        Ok(c)
    }
}

/// `--preset`: the names of [`Preset::ALL`], listed in `--help` and in errors.
pub fn preset_arg() -> impl TypedValueParser<Value = Preset> {
    PossibleValuesParser::new(Preset::ALL.map(Preset::name)).map(|s| s.parse().expect("a listed name"))
}

/// `--joints`: the names of [`JointLayout::ALL`].
pub fn layout_arg() -> impl TypedValueParser<Value = JointLayout> {
    PossibleValuesParser::new(JointLayout::ALL.map(JointLayout::name))
        .map(|s| s.parse().expect("a listed name"))
}

/// `--precision`: the names of [`Precision::ALL`].
pub fn precision_arg() -> impl TypedValueParser<Value = Precision> {
    PossibleValuesParser::new(Precision::ALL.map(Precision::name)).map(|s| s.parse().expect("a listed name"))
}

/// A variant name: the names of [`Variant::ALL`], listed in `--help` and in errors.
pub fn variant_arg() -> impl TypedValueParser<Value = Variant> {
    PossibleValuesParser::new(Variant::ALL.map(Variant::name)).map(|s| s.parse().expect("a listed name"))
}

/// A progress bar with ETA and the latest losses.
pub struct Progress {
    bar: ProgressBar,
    last_val: Option<f64>,
}

impl Progress {
    /// A hidden bar when stderr is not a terminal keeps logs clean.
    pub fn new() -> Self {
        let bar = ProgressBar::new(0).with_style(
            ProgressStyle::with_template("{bar:30} {pos}/{len} steps {per_sec} eta {eta} {msg}")
                .expect("template")
                .progress_chars("=> "),
        );
        Self { bar, last_val: None }
    }
}

impl Progress {
    /// A line above the bar, or on stdout when the bar is hidden (not a terminal), so that logs
    /// keep the stage reports.
    fn say(&self, line: String) {
        if self.bar.is_hidden() { println!("{line}") } else { self.bar.println(line) }
    }
}

impl Observer for Progress {
    fn opened(&mut self, train_frames: Option<usize>, dedup: Option<(usize, usize)>) {
        match (train_frames, dedup) {
            (_, Some((before, kept))) => self.say(format!(
                "training frames: {kept} of {before} kept by the redundancy removal ({:.1} %)",
                100.0 * kept as f64 / before.max(1) as f64
            )),
            (Some(n), None) => self.say(format!("training frames: {n}")),
            (None, None) => {}
        }
    }
    fn centred(&mut self, r: &CentreReport, kept: Option<&Path>) {
        let stats = |e: handtree_data::CentreErrorStats| {
            format!("{:.1} mm median, {:.1} mm p90", e.median_mm, e.p90_mm)
        };
        let show = |e: &Option<handtree_data::CentreErrorStats>| e.map(stats).unwrap_or_else(|| "-".into());
        let coarse = r.coarse_error.map(|e| format!(" (coarse pass alone {})", stats(e)));
        let chosen = r.chosen_error.map(|e| format!(", the candidate the hand score chose {}", stats(e)));
        let when = match kept {
            Some(dir) => format!("kept from {}, trained in {:.0} s", dir.display(), r.seconds),
            None => format!("{:.0} s", r.seconds),
        };
        self.say(format!(
            "centres ({when}): depth estimate {}{}; test-time centre{} {}{} (calibration frames)",
            show(&r.estimate_error),
            chosen.unwrap_or_default(),
            if r.refined { ", refined by the centre network," } else { "" },
            show(&r.calibration_error),
            coarse.unwrap_or_default()
        ));
    }
    fn precision(&mut self, precision: Precision, why: &str) {
        // libgomp's spin count where it is set (the training commands set it: `main`).
        let spin =
            std::env::var("GOMP_SPINCOUNT").map(|n| format!(", GOMP_SPINCOUNT={n}")).unwrap_or_default();
        self.say(format!("precision: {precision} ({why}{spin})"));
    }
    fn started(&mut self, step: usize, total: usize) {
        self.bar.set_length(total as u64);
        self.bar.set_position(step as u64);
        self.bar.reset_eta();
    }
    fn stepped(&mut self, step: usize, v: &LossValues) {
        self.bar.set_position(step as u64);
        if step.is_multiple_of(10) {
            let val = self.last_val.map(|m| format!(" | val {m:.1} mm")).unwrap_or_default();
            self.bar.set_message(format!("loss {:.0}{val}", v.total));
        }
    }
    fn validated(&mut self, step: usize, mean_mm: f64) {
        self.last_val = Some(mean_mm);
        self.say(format!("step {step}: held-out mean error {mean_mm:.2} mm"));
    }
}

/// Runs `handtree train`: alone, as the launcher of `--nproc` ranks, or as one rank of a job
/// (torchrun's environment set).
pub fn run(args: TrainArgs) -> Result<()> {
    let config = args.config()?;
    if !(args.dist_timeout.is_finite() && args.dist_timeout > 0.0) {
        anyhow::bail!("--dist-timeout must be a positive number of seconds");
    }
    if let Some(n) = args.nproc {
        return launch::run_local(n);
    }
    let env = WorldEnv::from_env()?;
    if args.resume && env.as_ref().is_none_or(|e| e.rank == 0) {
        for change in amend_run(&args.out, args.steps, args.minutes, &args.sets)? {
            println!("{}: {change}", args.out.join("config.toml").display());
        }
    }
    let Some(env) = env else {
        let device = args.device.device()?;
        println!("training {} into {} on {device:?}{}", config.name, args.out.display(), starting(&config));
        return train_and_report(&args, &config, device, None);
    };
    let rank = format!("rank {} of {}", env.rank, env.world_size);
    let device = DataParallel::device(&env, args.device.device()?);
    let timeout = Duration::from_secs_f64(args.dist_timeout);
    let parallel = DataParallel::join(&env, device, timeout).with_context(|| rank.clone())?;
    if parallel.is_writer() {
        println!(
            "training {} into {} on {device:?}, {} ranks (data parallel, libtorch c10d){}",
            config.name,
            args.out.display(),
            env.world_size,
            starting(&config)
        );
    }
    train_and_report(&args, &config, device, Some(&parallel)).with_context(|| rank)
}

/// `", starting from RUN"` for a fine-tuning run (`train.init_from`), else nothing.
fn starting(config: &RunConfig) -> String {
    config.train.init_from.as_ref().map(|d| format!(", starting from {}", d.display())).unwrap_or_default()
}

/// Trains and prints the summary (rank 0, or a lone process; the other ranks stay quiet).
fn train_and_report(
    args: &TrainArgs,
    config: &RunConfig,
    device: handtree_model::Device,
    parallel: Option<&DataParallel>,
) -> Result<()> {
    if !parallel.is_none_or(DataParallel::is_writer) {
        train_parallel(&args.out, config, args.resume, device, parallel, &mut Silent)?;
        return Ok(());
    }
    let mut progress = Progress::new();
    let summary = train_parallel(&args.out, config, args.resume, device, parallel, &mut progress)?;
    progress.bar.finish_and_clear();
    println!(
        "{} steps ({} this session, {:.0} s, {:.1} images/s); held-out mean error {:.2} mm{}{}",
        summary.steps,
        summary.session_steps,
        summary.session_seconds,
        summary.images_per_second,
        summary.val_mean_mm,
        match summary.averaged {
            0 => String::new(),
            n => format!(" (the mean of the weights at {n} checkpoints, train.average_from)"),
        },
        if summary.stopped_by_budget { " (stopped by the time budget)" } else { "" }
    );
    if summary.skipped.count > 0 {
        eprintln!(
            "warning: {} reads of unreadable training frames were skipped (data.unreadable = \"skip\"); the first:",
            summary.skipped.count
        );
        for e in &summary.skipped.first {
            eprintln!("  {e}");
        }
    }
    Ok(())
}
