//! Training, stage by stage: the run folder is laid out (config, palm template); stage 1 trains
//! the centre network and measures the test-time centre's error (`centre_training`); the
//! held-out set is built on the test-time centres (`held_out`); stage 2 trains the pose network
//! with SGD on crops jittered by that measured error, logging held-out scores and writing
//! checkpoints; the final weights are written last.
//!
//! Data parallelism (`data_parallel`): rank 0 does all of the above but stage 2's steps alone
//! ([`prepare`]) and hands the others what they need ([`share`]); in stage 2 every rank computes
//! the gradient of its share of each batch and the shares' gradients are all-reduced before the
//! step, so that N ranks take the steps of one process. Rank 0 alone validates and writes.
//!
//! Determinism: weights are initialised from the seed, batch k holds samples k*B.., and dropout
//! draws from libtorch's generator re-seeded from (seed, step, rank) at every step, so a run
//! resumed from a checkpoint (with the same number of ranks) ends with exactly the weights of an
//! uninterrupted run.

use std::collections::HashMap;
use std::io::Write as _;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use handtree_core::{PalmTemplate, write_atomic};
use handtree_data::{CentreSource, LabelledFrames};
use tch::{Device, Kind, Tensor};

use crate::batch::BatchTensors;
use crate::centre_net::{CentreConfig, CentreNet};
use crate::centre_training::train_centre_net;
use crate::config::{RunConfig, TrainConfig};
use crate::data_parallel::DataParallel;
use crate::error::{TrainError, run_err};
use crate::held_out::{HeldOut, batch_spec};
use crate::loss::{LossValues, loss};
use crate::model::{Model, read_template, step_seed};
use crate::optimizer::Sgd;
use crate::pipeline::{Augment, Augmentation, Pipeline, Shard};
use crate::precision::Precision;
use crate::run_dir::{CentreReport, Checkpoint, MetricsPoint, RunDir};
use crate::sources::RunFrames;
use crate::weight_average::WeightAverage;

/// Progress reports during training (the command line draws a progress bar from them).
pub trait Observer {
    /// The run's frames are open: training frames (`None`: an endless stream) and the
    /// redundancy removal's (before, kept), where it ran.
    fn opened(&mut self, _train_frames: Option<usize>, _dedup: Option<(usize, usize)>) {}
    /// Stage 1 ended: the centre network is trained, or kept from the folder `kept` (the run's
    /// own on resume, or the one it starts from), and its error measured.
    fn centred(&mut self, _report: &CentreReport, _kept: Option<&Path>) {}
    /// Training starts at `step` of `total` (again when a budget-planned run fixes its steps).
    fn started(&mut self, _step: usize, _total: usize) {}
    /// A step finished.
    fn stepped(&mut self, _step: usize, _values: &LossValues) {}
    /// A validation finished.
    fn validated(&mut self, _step: usize, _mean_mm: f64) {}
    /// The pose network trains in `precision` (resolved), for the reason given.
    fn precision(&mut self, _precision: Precision, _why: &str) {}
}

/// An observer that ignores everything.
pub struct Silent;
impl Observer for Silent {}

/// The outcome of a training run.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TrainSummary {
    /// Steps completed in total (including earlier sessions of a resumed run).
    pub steps: usize,
    /// Steps run in this session.
    pub session_steps: usize,
    /// Seconds of training in this session.
    pub session_seconds: f64,
    /// Training images per second in this session.
    pub images_per_second: f64,
    /// Held-out mean 3D error at the end (mm).
    pub val_mean_mm: f64,
    /// Whether the time budget ended the run before its steps.
    pub stopped_by_budget: bool,
    /// The centre stage's report (its errors on calibration and held-out frames).
    pub centre: CentreReport,
    /// The pose network's training arithmetic (resolved: fp32 or bf16).
    pub precision: Precision,
    /// Processes that trained (data parallelism; 1 alone).
    pub world_size: usize,
    /// Training frames skipped as unreadable in this session (`data.unreadable = "skip"`).
    pub skipped: handtree_data::SkippedFrames,
    /// How many checkpoints' weights the final weights average (`train.average_from`; 0: the
    /// last step's weights).
    pub averaged: usize,
}

/// The learning rate at `step`.
pub fn learning_rate(c: &crate::config::TrainConfig, step: usize) -> f64 {
    c.lr * c.lr_gamma.powi(c.lr_steps.iter().filter(|&&s| step >= s).count() as i32)
}

/// The palm template: the mean of the `viewpoint` joints (`ModelConfig::viewpoint_joints`) of
/// the first `n` training frames.
fn template_from(
    frames: &dyn LabelledFrames,
    n: usize,
    viewpoint: &[usize],
) -> Result<PalmTemplate, TrainError> {
    let n = frames.len().map_or(n, |len| n.min(len));
    let mut reader = frames.reader();
    let mut palms = Vec::with_capacity(n);
    for i in 0..n as u64 {
        // The labels alone: a synthetic frame is not drawn (a file is read whole).
        let joints = reader.read_part(i, &|_, _| Some(handtree_core::PixelBox::default()))?.joints;
        palms.push(viewpoint.iter().map(|&j| joints[j]).collect());
    }
    Ok(PalmTemplate::mean_of(&palms))
}

/// Appends one JSON line to the metrics log.
fn log_line(path: &Path, value: &serde_json::Value) -> Result<(), TrainError> {
    let mut f =
        std::fs::OpenOptions::new().create(true).append(true).open(path).map_err(|e| run_err(path, e))?;
    let mut line = serde_json::to_string(value).expect("JSON");
    line.push('\n');
    f.write_all(line.as_bytes()).map_err(|e| run_err(path, e))
}

/// Keeps the metrics lines up to `step` (those a resumed run will not write again).
fn truncate_log(path: &Path, step: usize) -> Result<(), TrainError> {
    let Ok(text) = std::fs::read_to_string(path) else { return Ok(()) };
    let kept: String = text
        .lines()
        .filter(|l| MetricsPoint::parse(l).is_some_and(|p| p.step <= step))
        .map(|l| format!("{l}\n"))
        .collect();
    write_atomic(path, kept.as_bytes()).map_err(|e| run_err(path, e))
}

/// What identifies the centre network a run needs: its configuration, data and seed. A run
/// folder whose `centre.json` carries the same key keeps its centre network (resume, or an
/// ablation that trains it once for every method). The jitter cap is left out: it picks among
/// the measured offsets, after stage 1, and does not change the network (runs from before the
/// cap have none in their key, so theirs are unchanged).
fn centre_key(config: &RunConfig) -> String {
    let centre = CentreConfig { jitter_max_mm: 0.0, ..config.centre.clone() };
    key_of(config, &centre)
}

fn key_of(config: &RunConfig, centre: &CentreConfig) -> String {
    let data = toml::to_string(&config.data).unwrap_or_default();
    let centre = toml::to_string(centre).unwrap_or_default();
    format!("seed {}\n{centre}\n{data}", config.train.seed)
}

/// Whether a `centre.json` key `stored` names the centre network `config` needs: [`centre_key`],
/// as written now or as read again ([`key_read_again`]), which also covers the keys of runs of
/// 2026-12-23 (their cap included) and keys written before a setting existed.
fn centre_key_matches(stored: &str, config: &RunConfig) -> bool {
    let key = centre_key(config);
    stored == key || key_read_again(stored).is_some_and(|k| k == key)
}

/// `stored` read back into its seed, centre settings and data settings and written again as
/// [`centre_key`] writes it: the cap left out, and a setting added since the key was written at
/// its default (the value the run's own config.toml reads for it: a file without `scene.reach`
/// reads it off), so the centre network trained then is still found for the run it was trained
/// for. `None` where the key does not read (a setting since removed or renamed): the network is
/// trained again.
fn key_read_again(stored: &str) -> Option<String> {
    let (seed, rest) = stored.split_once('\n')?;
    // The data settings are a table tagged by `source`, the first line they write.
    let at = if rest.starts_with("source = ") { 0 } else { rest.find("\nsource = ")? + 1 };
    let (centre, data) = rest.split_at(at);
    let centre = CentreConfig { jitter_max_mm: 0.0, ..toml::from_str(centre).ok()? };
    let data: crate::config::DataConfig = toml::from_str(data).ok()?;
    let (centre, data) = (toml::to_string(&centre).ok()?, toml::to_string(&data).ok()?);
    Some(format!("{seed}\n{centre}\n{data}"))
}

/// The settings `train --resume` may change in a run's configuration: its schedule, which
/// says when the run stops, validates and saves, and the rates of the steps it has not taken.
pub const RESUME_SETTINGS: [&str; 6] = [
    "train.steps",
    "train.lr_steps",
    "train.minutes",
    "train.eval_every",
    "train.checkpoint_every",
    "train.average_from",
];

/// Changes the schedule of the run in `dir` before it is resumed, in its config.toml (written
/// atomically): `steps` moves its end (a finished run trains on from its last checkpoint, a
/// long one ends sooner; the learning-rate drops still ahead keep their fractions of the run,
/// those passed stay: [`crate::config::TrainConfig::move_end`]), `minutes` sets the whole run's
/// time budget (earlier sessions included), and `sets` (`KEY=VALUE`, applied last, as for a
/// new run) may set any of [`RESUME_SETTINGS`]. Everything else was fixed when the run began: a
/// `--set` that changes it, a drop moved among the steps already taken, or an end before them
/// is refused, and the folder is left as it was. Returns what changed, one line each (none
/// when the values are the run's already).
pub fn amend_run(
    dir: &Path,
    steps: Option<usize>,
    minutes: Option<f64>,
    sets: &[String],
) -> Result<Vec<String>, TrainError> {
    let run = RunDir::new(dir);
    let path = run.config();
    let text = std::fs::read_to_string(&path).map_err(|e| run_err(&path, format!("cannot resume: {e}")))?;
    let before = RunConfig::from_toml(&text, &path.display().to_string())
        .map_err(|e| TrainError::Run(e.to_string()))?;
    let (done, seconds) =
        if run.checkpoint().exists() { Checkpoint::progress(&run.checkpoint())? } else { (0, 0.0) };
    let mut after = before.clone();
    if let Some(total) = steps.filter(|&s| s != before.train.steps) {
        after.train.move_end(done, total);
        after.train.plan_from_minutes = false;
    }
    if let Some(m) = minutes {
        after.train.minutes = m;
    }
    let mut after = after.with_overrides(sets).map_err(|e| TrainError::Run(e.to_string()))?;
    // Whatever lies outside the schedule must be the run's own.
    let outside = RunConfig { train: before.train.clone(), ..after.clone() };
    let sections = [
        ("model", outside.model != before.model),
        ("loss", outside.loss != before.loss),
        ("data", outside.data != before.data),
        ("augment", outside.augment != before.augment),
        ("centre", outside.centre != before.centre),
        ("name", outside.name != before.name),
    ];
    let without_schedule = |t: &TrainConfig| TrainConfig {
        steps: 0,
        lr_steps: Vec::new(),
        minutes: 0.0,
        eval_every: 0,
        checkpoint_every: 0,
        plan_from_minutes: false,
        average_from: 0,
        ..t.clone()
    };
    let changed: Vec<&str> = sections
        .into_iter()
        .chain([("other train settings", without_schedule(&after.train) != without_schedule(&before.train))])
        .filter_map(|(k, c)| c.then_some(k))
        .collect();
    if !changed.is_empty() {
        return Err(run_err(
            &path,
            format!(
                "a resumed run keeps its {}: only {} change on resume",
                changed.join(", "),
                RESUME_SETTINGS.join(", ")
            ),
        ));
    }
    let (b, a) = (&before.train, &mut after.train);
    if a.steps < done.max(1) {
        return Err(run_err(
            &run.checkpoint(),
            format!("has taken {done} steps: the run cannot end at step {}", a.steps),
        ));
    }
    let taken = |drops: &[usize]| drops.iter().copied().filter(|&s| s < done).collect::<Vec<_>>();
    if taken(&a.lr_steps) != taken(&b.lr_steps) {
        return Err(run_err(
            &run.checkpoint(),
            format!(
                "has taken {done} steps: learning-rate drops among them ({:?}) cannot move (asked: {:?})",
                taken(&b.lr_steps),
                a.lr_steps
            ),
        ));
    }
    // The average holds the checkpoints from its first step on: it cannot begin among the steps
    // taken, nor move once it has begun.
    let begun = |from: usize| from > 0 && from <= done;
    if a.average_from != b.average_from && (begun(a.average_from) || begun(b.average_from)) {
        return Err(run_err(
            &run.checkpoint(),
            format!(
                "has taken {done} steps: the weight average (train.average_from {}) cannot move to {} among them",
                b.average_from, a.average_from
            ),
        ));
    }
    let mut changes = Vec::new();
    if a.average_from != b.average_from {
        changes.push(format!("weights averaged from step {} -> {}", b.average_from, a.average_from));
    }
    if (a.steps, &a.lr_steps) != (b.steps, &b.lr_steps) {
        changes.push(format!(
            "steps {} -> {} (learning-rate drops {:?} -> {:?}; {done} taken)",
            b.steps, a.steps, b.lr_steps, a.lr_steps
        ));
    }
    if a.minutes != b.minutes {
        changes.push(format!(
            "time budget {} -> {} minutes for the whole run ({:.1} spent)",
            b.minutes,
            a.minutes,
            seconds / 60.0
        ));
    }
    if (a.eval_every, a.checkpoint_every) != (b.eval_every, b.checkpoint_every) {
        changes.push(format!(
            "validation every {} -> {} steps, checkpoint every {} -> {}",
            b.eval_every, a.eval_every, b.checkpoint_every, a.checkpoint_every
        ));
    }
    if !changes.is_empty() {
        after.validate().map_err(|e| TrainError::Run(e.to_string()))?;
        write_atomic(&path, after.to_toml().as_bytes()).map_err(|e| run_err(&path, e))?;
    }
    Ok(changes)
}

/// Stage 1: the run's centre network and its report, trained now or kept from the folder.
/// Returns them with the seconds spent in this call and the folder kept from (`None`: trained).
/// `init`: the run the pose network starts from (`train.init_from`), whose centre network is
/// kept where its key matches, and written into `run`.
fn centre_stage(
    run: &RunDir,
    init: Option<&RunDir>,
    config: &RunConfig,
    frames: &dyn LabelledFrames,
    device: Device,
) -> Result<(Option<CentreNet>, CentreReport, f64, Option<std::path::PathBuf>), TrainError> {
    for (from, own) in std::iter::once((run, true)).chain(init.map(|i| (i, false))) {
        let Some(report) = from.read_centre_report()?.filter(|r| centre_key_matches(&r.key, config)) else {
            continue;
        };
        let net = if report.refined {
            Some(CentreNet::load(&config.centre, &from.centre_net(), device).map_err(TrainError::Run)?)
        } else {
            None
        };
        if !own {
            if let Some(net) = &net {
                net.save(&run.centre_net())?;
            }
            write_centre_report(run, &report)?;
        }
        return Ok((net, report, 0.0, Some(from.dir.clone())));
    }
    let key = centre_key(config);
    let (net, mut report) = train_centre_net(frames, &config.centre, config.train.seed, device)?;
    report.key = key;
    if let Some(net) = &net {
        net.save(&run.centre_net())?;
    }
    write_centre_report(run, &report)?;
    let seconds = report.seconds;
    Ok((net, report, seconds, None))
}

fn write_centre_report(run: &RunDir, report: &CentreReport) -> Result<(), TrainError> {
    let text = serde_json::to_string_pretty(report).expect("JSON");
    write_atomic(&run.centre_report(), text.as_bytes()).map_err(|e| run_err(&run.centre_report(), e))
}

/// Steps measured to plan a run from its time budget (after a few warm-up steps).
const PLAN_WARMUP: usize = 5;
const PLAN_STEPS: usize = 20;

/// Trains (or, with `resume`, continues) the run in `dir` with `config` (its augmentation
/// applies to the training samples), in this process alone. A new run that fails before its
/// first checkpoint (bad input, say) leaves no folder behind when this call created it; one
/// that fails later keeps its folder and last checkpoint, to resume from.
pub fn train(
    dir: &Path,
    config: &RunConfig,
    resume: bool,
    device: Device,
    observer: &mut dyn Observer,
) -> Result<TrainSummary, TrainError> {
    train_parallel(dir, config, resume, device, None, observer)
}

/// [`train`] as one rank of a data-parallel job (`parallel`; `None`: alone). Every rank is
/// called with the same arguments; rank 0's configuration, run folder and checkpoint are the
/// ones used, and only rank 0 writes (the others' summary has no held-out error).
pub fn train_parallel(
    dir: &Path,
    config: &RunConfig,
    resume: bool,
    device: Device,
    parallel: Option<&DataParallel>,
    observer: &mut dyn Observer,
) -> Result<TrainSummary, TrainError> {
    let writer = parallel.is_none_or(DataParallel::is_writer);
    let created = writer && !resume && !dir.exists();
    let result = train_in(dir, config, resume, device, parallel, observer);
    if result.is_err() && created && !RunDir::new(dir).checkpoint().exists() {
        let _ = std::fs::remove_dir_all(dir);
    }
    result
}

/// A run ready for stage 2's steps: everything [`prepare`] made (or, on ranks other than 0,
/// [`share`] received).
struct Prepared {
    /// The run's configuration, precision resolved.
    config: RunConfig,
    frames: RunFrames,
    template: PalmTemplate,
    centre_report: CentreReport,
    model: Model,
    sgd: Sgd,
    /// The step the session starts at, and the training seconds before it.
    start: usize,
    elapsed_before: f64,
    /// The held-out set (rank 0 only).
    val: Option<HeldOut>,
    /// The weights' running mean, where the run averages them (rank 0 only; from the checkpoint
    /// on resume).
    average: Option<WeightAverage>,
}

/// Rank 0's (a lone process's) preparation: the configuration (read back on resume), the run
/// folder, the palm template, stage 1, the pose network (from the checkpoint on resume) and the
/// held-out set. `world`: the ranks that will train.
fn prepare(
    run: &RunDir,
    config: &RunConfig,
    resume: bool,
    device: Device,
    world: usize,
    observer: &mut dyn Observer,
) -> Result<Prepared, TrainError> {
    let dir = run.dir.as_path();
    let mut config = if resume {
        let text = std::fs::read_to_string(run.config())
            .map_err(|e| run_err(&run.config(), format!("cannot resume: {e}")))?;
        RunConfig::from_toml(&text, &run.config().display().to_string())
            .map_err(|e| TrainError::Run(e.to_string()))?
    } else {
        if run.checkpoint().exists() {
            return Err(run_err(
                dir,
                "already holds a run; pass --resume to continue it or choose another folder",
            ));
        }
        config.clone()
    };
    if config.train.batch < world {
        return Err(TrainError::Run(format!(
            "a batch of {} cannot be shared by {world} ranks: every rank needs a sample",
            config.train.batch
        )));
    }
    // `auto` becomes what this machine computes in, written into the run's config below: a
    // resume computes as the run began.
    let (precision, why) = config.train.precision.resolve(device);
    config.train.precision = precision;
    observer.precision(precision, &why);
    // The data is opened (and every label file checked) before the run folder is made, so that
    // bad input leaves nothing behind.
    let frames = RunFrames::open(&config)?;
    observer.opened(frames.train.len(), frames.dedup);
    // The run started from (fine-tuning) is checked before anything is written too; a run
    // resumed from its checkpoint no longer needs it.
    let from_checkpoint = resume && run.checkpoint().exists();
    let init = config.train.init_from.as_deref().filter(|_| !from_checkpoint).map(RunDir::new);
    let init_template = match &init {
        Some(from) => Some(init_source(from)?),
        None => None,
    };
    std::fs::create_dir_all(dir).map_err(|e| run_err(dir, e))?;
    // A run killed while it wrote a file left that file's temporary sibling; the resume that
    // rewrites the file would keep it forever.
    handtree_core::remove_stale_temps(dir).map_err(|e| run_err(dir, e))?;
    let template = if resume {
        read_template(&run.template())?
    } else {
        // A network and its palm template belong together: a fine-tuned one keeps its own.
        let template = match init_template {
            Some(t) => t,
            None => template_from(&*frames.train, 256, &config.model.viewpoint_joints())?,
        };
        write_atomic(&run.config(), config.to_toml().as_bytes()).map_err(|e| run_err(&run.config(), e))?;
        let t = serde_json::to_string_pretty(&template).expect("JSON");
        write_atomic(&run.template(), t.as_bytes()).map_err(|e| run_err(&run.template(), e))?;
        let _ = std::fs::remove_file(run.metrics());
        template
    };

    // Stage 1: the centre network, and the centre error the pose network will meet.
    let (centre_net, mut centre_report, centre_seconds, kept) =
        centre_stage(run, init.as_ref(), &config, &*frames.train, device)?;
    observer.centred(&centre_report, kept.as_deref());

    // Stage 2's network, optimiser and starting point.
    let (mut model, mut sgd) = pose_network(&config, &template, device)?;
    model.centre = centre_net;
    let names: Vec<String> = model.named_params().into_iter().map(|(n, _)| n).collect();
    let (mut start, mut elapsed_before) = (0, centre_seconds);
    let mut average = None;
    if from_checkpoint {
        let ck = Checkpoint::read(&run.checkpoint(), &names)?;
        if ck.world_size != world {
            return Err(run_err(
                &run.checkpoint(),
                format!(
                    "was written by a run on {} rank(s); resume it with --nproc {} (on {world} the steps \
                     would split differently and the run would not continue exactly)",
                    ck.world_size, ck.world_size
                ),
            ));
        }
        let tensors: HashMap<String, Tensor> = ck.params.into_iter().collect();
        model.copy_in(&tensors, "", &run.checkpoint())?;
        tch::no_grad(|| {
            for ((_, m), b) in ck.momentum.iter().zip(&mut sgd.buffers) {
                b.copy_(m);
            }
        });
        (start, elapsed_before) = (ck.step, ck.seconds);
        average = ck.average;
        truncate_log(&run.metrics(), start)?;
    } else if let Some(from) = &init {
        model.copy_in_run(from)?;
    }
    let spec = batch_spec(&config, template.clone());
    let val = HeldOut::build(&*frames.held_out, config.train.val_samples, &model.localiser(), &spec)?;
    if average.is_none() && config.train.average_from > 0 {
        average = Some(WeightAverage::new(&model.named_params()));
    }
    centre_report.held_out_error = val.centre_error();
    write_centre_report(run, &centre_report)?;
    Ok(Prepared {
        config,
        frames,
        template,
        centre_report,
        model,
        sgd,
        start,
        elapsed_before,
        val: Some(val),
        average,
    })
}

/// Checks the run a new run starts from (`train.init_from`) and returns its palm template: a
/// shipped folder's checksums hold, and it has trained weights. Its weights' shapes are checked
/// as they are copied in (after the run's own network is built).
fn init_source(from: &RunDir) -> Result<PalmTemplate, TrainError> {
    if !from.dir.is_dir() {
        return Err(run_err(&from.dir, "train.init_from: no such run folder"));
    }
    if from.checksums().is_file() {
        from.verify_checksums()?;
    }
    if !from.model().is_file() && !from.checkpoint().is_file() {
        return Err(run_err(
            &from.dir,
            "train.init_from: holds no trained weights (model.safetensors or checkpoint.safetensors)",
        ));
    }
    read_template(&from.template())
}

/// A freshly initialised pose network in the run's precision (weights from the seed) and its
/// optimiser with zeroed momentum.
fn pose_network(
    config: &RunConfig,
    template: &PalmTemplate,
    device: Device,
) -> Result<(Model, Sgd), TrainError> {
    let mut model = Model::new(config, template.clone(), device)?;
    model.net.set_precision(config.train.precision, config.train.conv_layout, device);
    let t = &config.train;
    let sgd = Sgd::for_named(&model.named_params(), t.momentum, t.weight_decay, t.decay_biases);
    Ok((model, sgd))
}

/// Data parallelism's hand-over: rank 0 gives the others its configuration, template and centre
/// report (or the error that stopped it, which stops them too), then its weights, momentum and
/// starting point; the others open their own training frames and build the same network.
fn share(
    parallel: &DataParallel,
    prepared: Option<Result<Prepared, TrainError>>,
    device: Device,
) -> Result<Prepared, TrainError> {
    let text = match &prepared {
        Some(Ok(p)) => Ok(serde_json::json!({
            "config": p.config.to_toml(), "template": p.template, "centre": p.centre_report,
        })
        .to_string()),
        Some(Err(e)) => Err(e.to_string()),
        None => Ok(String::new()),
    };
    let shared = parallel.share_text(text);
    let mut p = match prepared {
        Some(Err(e)) => return Err(e),
        Some(Ok(p)) => {
            shared?;
            p
        }
        None => {
            let text = shared?;
            let bad = |what: &str| TrainError::Run(format!("rank 0 sent a malformed {what}"));
            let v: serde_json::Value = serde_json::from_str(&text).map_err(|_| bad("hand-over"))?;
            let config = RunConfig::from_toml(
                v["config"].as_str().ok_or_else(|| bad("configuration"))?,
                "rank 0's configuration",
            )
            .map_err(|e| TrainError::Run(e.to_string()))?;
            let template: PalmTemplate =
                serde_json::from_value(v["template"].clone()).map_err(|_| bad("template"))?;
            let centre_report: CentreReport =
                serde_json::from_value(v["centre"].clone()).map_err(|_| bad("centre report"))?;
            let frames = RunFrames::open(&config)?;
            let (model, sgd) = pose_network(&config, &template, device)?;
            Prepared {
                config,
                frames,
                template,
                centre_report,
                model,
                sgd,
                start: 0,
                elapsed_before: 0.0,
                val: None,
                average: None,
            }
        }
    };
    let mut state: Vec<Tensor> = p.model.named_params().into_iter().map(|(_, t)| t).collect();
    state.extend(p.sgd.buffers.iter().map(Tensor::shallow_clone));
    parallel.share_tensors(&state)?;
    let mut numbers = [p.start as f64, p.elapsed_before];
    parallel.share_numbers(&mut numbers)?;
    (p.start, p.elapsed_before) = (numbers[0] as usize, numbers[1]);
    Ok(p)
}

/// The seed of a rank's dropout at `step`: rank 0's is a lone process's.
fn dropout_seed(seed: u64, step: usize, rank: usize) -> i64 {
    step_seed(seed ^ (rank as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15), step)
}

fn train_in(
    dir: &Path,
    config: &RunConfig,
    resume: bool,
    device: Device,
    parallel: Option<&DataParallel>,
    observer: &mut dyn Observer,
) -> Result<TrainSummary, TrainError> {
    let run = RunDir::new(dir);
    let (rank, world) = parallel.map_or((0, 1), |p| (p.rank(), p.world_size()));
    let writer = rank == 0;
    let threads = parallel.map_or(config.train.threads, |p| p.threads(config.train.threads));
    if threads > 0 {
        tch::set_num_threads(threads as i32);
    }
    let prepared = writer.then(|| prepare(&run, config, resume, device, world, observer));
    let Prepared {
        mut config,
        frames,
        template,
        centre_report,
        model,
        mut sgd,
        start,
        elapsed_before,
        val,
        mut average,
    } = match parallel {
        None => prepared.expect("a lone process is rank 0")?,
        Some(p) => share(p, prepared, device)?,
    };
    let precision = config.train.precision;
    let params: Vec<Tensor> = model.named_params().into_iter().map(|(_, t)| t).collect();

    // Stage 2: the pose network, on this rank's share of every batch.
    let shard = Shard { rank, world };
    let share = shard.range(config.train.batch);
    let spec = batch_spec(&config, template);
    let augment: Arc<dyn Augment> =
        Arc::new(Augmentation { config: config.augment, layout: config.model.joints });
    let jitter = if config.centre.jitter {
        CentreSource::Jittered {
            residuals: Arc::new(config.centre.jitter_offsets(&centre_report.residuals_mm)),
            seed: config.train.seed,
        }
    } else {
        CentreSource::GroundTruth
    };
    let mut pipeline = Pipeline::start(
        frames.train.clone(),
        jitter,
        augment,
        spec,
        start as u64,
        config.train.workers,
        2,
        shard,
    );
    // The loss terms and rank 0's budget verdict travel with the gradients.
    const EXTRA: usize = 7;
    let mut sync = parallel.map(|p| p.gradients(&params, EXTRA));
    let save_checkpoint = |model: &Model,
                           step: usize,
                           seconds: f64,
                           sgd: &Sgd,
                           average: Option<&WeightAverage>|
     -> Result<(), TrainError> {
        let params = model.named_params();
        let momentum =
            params.iter().zip(&sgd.buffers).map(|((n, _), b)| (n.clone(), b.shallow_clone())).collect();
        let average = average.map(WeightAverage::shallow_clone);
        Checkpoint { step, seconds, params, momentum, world_size: world, average }.write(&run.checkpoint())
    };
    observer.started(start, config.train.steps);
    let t0 = Instant::now();
    let mut step = start;
    let out_of_time =
        |c: &crate::config::TrainConfig, seconds: f64| c.minutes > 0.0 && seconds >= c.minutes * 60.0;
    // A resumed run whose budget was already spent trains no further; a fresh run trains at
    // least one step (its centre stage may have taken a small budget whole).
    let mut stopped_by_budget =
        start > 0 && step < config.train.steps && out_of_time(&config.train, elapsed_before);
    let mut window = (LossValues::default(), 0usize);
    // The clock and step of the last plan (or of the speed measurement's start).
    let planning = config.train.plan_from_minutes && config.train.minutes > 0.0;
    let mut plan_clock: Option<(Instant, usize)> = None;
    while step < config.train.steps && !stopped_by_budget {
        let c = &config.train;
        let lr = learning_rate(c, step);
        tch::manual_seed(dropout_seed(c.seed, step, rank));
        let data = pipeline.next_batch()?;
        let batch = BatchTensors::new(&data, device, Kind::Float);
        let out = model.net.forward(&batch.input, true);
        let l = loss(&out, &batch, &config.model, &config.loss);
        let mut values = l.values();
        Sgd::zero_grad(&params);
        out.backward(&l.objective);
        // Rank 0's clock decides the budget for every rank.
        let mut out_of_budget = writer && out_of_time(c, elapsed_before + t0.elapsed().as_secs_f64());
        if let Some(sync) = &mut sync {
            let mut extra = [0.0; EXTRA];
            for (e, v) in extra.iter_mut().zip(values.fields_mut()) {
                *e = *v;
            }
            extra[EXTRA - 1] = if out_of_budget { 1.0 } else { 0.0 };
            sync.all_reduce(&params, step + 1, &share, c.batch, &mut extra)?;
            for (v, e) in values.fields_mut().into_iter().zip(extra) {
                *v = e;
            }
            out_of_budget = extra[EXTRA - 1] > 0.0;
        }
        // Every rank sees the global batch's terms, so all of them stop here together.
        for (term, value) in values.named() {
            if !value.is_finite() {
                return Err(TrainError::NotFinite { step, term, value });
            }
        }
        let scale = if c.clip_grad_norm > 0.0 {
            let norm = Sgd::grad_norm(&params);
            if norm > c.clip_grad_norm { c.clip_grad_norm / norm } else { 1.0 }
        } else {
            1.0
        };
        sgd.step(&params, lr, scale);
        step += 1;
        observer.stepped(step, &values);
        window.0.add_scaled(&values, 1.0);
        window.1 += 1;
        let seconds = elapsed_before + t0.elapsed().as_secs_f64();
        // A run planned from its budget measures its speed (rank 0's), then fixes its steps and
        // lr drops, and revises them every tenth of the budget at the speed since the last plan.
        if planning {
            let budget = config.train.minutes * 60.0;
            let due = match plan_clock {
                None => step == start + PLAN_WARMUP,
                Some((_, s0)) if s0 == start + PLAN_WARMUP => step == s0 + PLAN_STEPS,
                Some((t, _)) => {
                    t.elapsed().as_secs_f64() >= budget / 10.0 && budget - seconds > budget / 10.0
                }
            };
            if due && plan_clock.is_none() {
                plan_clock = Some((Instant::now(), step));
            } else if let (true, Some((t, s0))) = (due, plan_clock) {
                let per_step = t.elapsed().as_secs_f64() / (step - s0) as f64;
                plan_clock = Some((Instant::now(), step));
                config.train.plan_steps(step, budget - seconds, per_step);
                if let Some(p) = parallel {
                    let mut plan: Vec<f64> = std::iter::once(config.train.steps)
                        .chain(config.train.lr_steps.iter().copied())
                        .map(|s| s as f64)
                        .collect();
                    p.share_numbers(&mut plan)?;
                    config.train.steps = plan[0] as usize;
                    config.train.lr_steps = plan[1..].iter().map(|&s| s as usize).collect();
                }
                if writer {
                    write_atomic(&run.config(), config.to_toml().as_bytes())
                        .map_err(|e| run_err(&run.config(), e))?;
                }
                observer.started(step, config.train.steps);
            }
        }
        let c = &config.train;
        // The time budget ends the run after this step: it still gets its validation point
        // (the curve ends where training ended) and its checkpoint.
        stopped_by_budget = step < c.steps && out_of_budget;
        let Some(val) = &val else { continue };
        if step.is_multiple_of(c.eval_every) || step == c.steps || stopped_by_budget {
            let train = window.0.divided(window.1.max(1) as f64);
            window = (LossValues::default(), 0);
            let scores = model.score(val);
            observer.validated(step, scores.mean_mm);
            log_line(
                &run.metrics(),
                &serde_json::json!({
                    "step": step, "images": step * c.batch, "seconds": seconds, "lr": lr,
                    "train": train, "val": scores.loss, "val_mean_mm": scores.mean_mm,
                    "centres": val.strategy.name(), "precision": precision.name(), "world_size": world,
                }),
            )?;
        }
        if step.is_multiple_of(c.checkpoint_every) || step == c.steps || stopped_by_budget {
            if let Some(avg) = average.as_mut().filter(|_| c.average_from > 0 && step >= c.average_from) {
                avg.add(&model.named_params());
            }
            save_checkpoint(&model, step, seconds, &sgd, average.as_ref())?;
        }
    }
    let session_seconds = t0.elapsed().as_secs_f64();
    let session_steps = step - start;
    // The run's weights: the mean of the checkpoints from `average_from` on, where it has any.
    let averaged = average.as_ref().map_or(0, |a| a.count);
    let val_mean_mm = match &val {
        Some(val) => {
            if let Some(avg) = average.as_ref().filter(|a| a.count > 0) {
                let mean: HashMap<String, Tensor> =
                    avg.mean.iter().map(|(n, t)| (n.clone(), t.shallow_clone())).collect();
                model.copy_in(&mean, "", &run.checkpoint())?;
            }
            model.save_weights(&run.model())?;
            model.score(val).mean_mm
        }
        None => f64::NAN,
    };
    if let Some(p) = parallel {
        p.finish(step)?;
    }
    Ok(TrainSummary {
        steps: step,
        session_steps,
        session_seconds,
        images_per_second: (session_steps * config.train.batch) as f64 / session_seconds.max(1e-9),
        val_mean_mm,
        stopped_by_budget,
        centre: centre_report,
        precision,
        world_size: world,
        skipped: frames.train.skipped(),
        averaged,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Preset;

    /// A key written before `scene.reach` existed (the shipped model's, 2026-12-20) has no
    /// `reach` line; read again it is the key of a configuration that reads reach off.
    #[test]
    fn a_key_from_before_a_setting_matches_its_default() {
        let mut config = RunConfig::preset(Preset::Tiny);
        // The realistic scenes as the shipped model's configuration reads them: reach off.
        if let crate::config::DataConfig::Synth { synth, .. } = &mut config.data {
            *synth = handtree_data::SynthConfig::realistic();
            synth.scene.reach = false;
        }
        let key = centre_key(&config);
        assert!(centre_key_matches(&key, &config));
        // The key as runs of 2026-12-23 wrote it, their cap included.
        let capped = CentreConfig { jitter_max_mm: 60.0, ..config.centre.clone() };
        assert!(centre_key_matches(&key_of(&config, &capped), &config), "a key with the cap matches");
        let without: String =
            key.lines().filter(|l| !l.starts_with("reach = ")).map(|l| format!("{l}\n")).collect();
        assert_ne!(without.trim_end(), key.trim_end(), "the scenes' key names reach");
        assert!(centre_key_matches(&without, &config), "a key without reach reads it off");
        // Anything else still tells networks apart: the seed, a centre setting, the data.
        config.train.seed += 1;
        assert!(!centre_key_matches(&without, &config));
        config.train.seed -= 1;
        config.centre.steps += 1;
        assert!(!centre_key_matches(&without, &config));
        config.centre.steps -= 1;
        let on = without.replace("[synth.scene]\n", "[synth.scene]\nreach = true\n");
        assert!(!centre_key_matches(&on, &config), "a key with reach on is another network");
        // A key that does not read is no match (the network is trained again), never a panic.
        assert!(!centre_key_matches("seed 1\nno such = [\n", &config));
        assert!(!centre_key_matches("", &config));
    }
}
