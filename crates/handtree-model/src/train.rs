//! Training, stage by stage: the run folder is laid out (config, palm template); stage 1 trains
//! the centre network and measures the test-time centre's error (`centre_training`); the
//! held-out set is built on the test-time centres (`held_out`); stage 2 trains the pose network
//! with SGD on crops jittered by that measured error, logging held-out scores and writing
//! checkpoints; the final weights are written last.
//!
//! Determinism: weights are initialised from the seed, batch k holds samples k*B.., and dropout
//! draws from libtorch's generator re-seeded from (seed, step) at every step, so a run resumed
//! from a checkpoint ends with exactly the weights of an uninterrupted run.

use std::collections::HashMap;
use std::io::Write as _;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use handtree_core::{PalmTemplate, write_atomic};
use handtree_data::{CentreSource, LabelledFrames};
use tch::{Device, Kind, Tensor};

use crate::batch::BatchTensors;
use crate::centre_net::CentreNet;
use crate::centre_training::train_centre_net;
use crate::config::RunConfig;
use crate::error::{TrainError, run_err};
use crate::held_out::{HeldOut, batch_spec};
use crate::loss::{LossValues, loss};
use crate::model::{Model, read_template, step_seed};
use crate::optimizer::Sgd;
use crate::pipeline::{Augment, Augmentation, Pipeline};
use crate::precision::Precision;
use crate::run_dir::{CentreReport, Checkpoint, MetricsPoint, RunDir};
use crate::sources::RunFrames;

/// Progress reports during training (the command line draws a progress bar from them).
pub trait Observer {
    /// The run's frames are open: training frames (`None`: an endless stream) and the
    /// redundancy removal's (before, kept), where it ran.
    fn opened(&mut self, _train_frames: Option<usize>, _dedup: Option<(usize, usize)>) {}
    /// Stage 1 ended: the centre network is trained (or kept) and its error measured.
    fn centred(&mut self, _report: &CentreReport) {}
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
}

/// The learning rate at `step`.
pub fn learning_rate(c: &crate::config::TrainConfig, step: usize) -> f64 {
    c.lr * c.lr_gamma.powi(c.lr_steps.iter().filter(|&&s| step >= s).count() as i32)
}

/// The palm template: the mean palm of the first `n` training frames.
fn template_from(frames: &dyn LabelledFrames, n: usize) -> Result<PalmTemplate, TrainError> {
    let n = frames.len().map_or(n, |len| n.min(len));
    let mut reader = frames.reader();
    let layout = frames.layout().hand();
    let mut palms = Vec::with_capacity(n);
    for i in 0..n as u64 {
        palms.push(layout.palm_of(reader.read(i)?.joints));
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
/// ablation that trains it once for every method).
fn centre_key(config: &RunConfig) -> String {
    let data = toml::to_string(&config.data).unwrap_or_default();
    let centre = toml::to_string(&config.centre).unwrap_or_default();
    format!("seed {}\n{centre}\n{data}", config.train.seed)
}

/// Stage 1: the run's centre network and its report, trained now or kept from the folder.
/// Returns them with the seconds spent in this call.
fn centre_stage(
    run: &RunDir,
    config: &RunConfig,
    frames: &dyn LabelledFrames,
    device: Device,
) -> Result<(Option<CentreNet>, CentreReport, f64), TrainError> {
    let key = centre_key(config);
    if let Some(report) = run.read_centre_report()?.filter(|r| r.key == key) {
        let net = if report.refined {
            Some(CentreNet::load(&config.centre, &run.centre_net(), device).map_err(TrainError::Run)?)
        } else {
            None
        };
        return Ok((net, report, 0.0));
    }
    let (net, mut report) = train_centre_net(frames, &config.centre, config.train.seed, device)?;
    report.key = key;
    if let Some(net) = &net {
        net.save(&run.centre_net())?;
    }
    write_centre_report(run, &report)?;
    let seconds = report.seconds;
    Ok((net, report, seconds))
}

fn write_centre_report(run: &RunDir, report: &CentreReport) -> Result<(), TrainError> {
    let text = serde_json::to_string_pretty(report).expect("JSON");
    write_atomic(&run.centre_report(), text.as_bytes()).map_err(|e| run_err(&run.centre_report(), e))
}

/// Steps measured to plan a run from its time budget (after a few warm-up steps).
const PLAN_WARMUP: usize = 5;
const PLAN_STEPS: usize = 20;

/// Trains (or, with `resume`, continues) the run in `dir` with `config` (its augmentation
/// applies to the training samples). A new run that fails (a malformed frame met in training,
/// say) leaves no folder behind when this call created it.
pub fn train(
    dir: &Path,
    config: &RunConfig,
    resume: bool,
    device: Device,
    observer: &mut dyn Observer,
) -> Result<TrainSummary, TrainError> {
    let created = !resume && !dir.exists();
    let result = train_in(dir, config, resume, device, observer);
    if result.is_err() && created {
        let _ = std::fs::remove_dir_all(dir);
    }
    result
}

fn train_in(
    dir: &Path,
    config: &RunConfig,
    resume: bool,
    device: Device,
    observer: &mut dyn Observer,
) -> Result<TrainSummary, TrainError> {
    let run = RunDir::new(dir);
    if config.train.threads > 0 {
        tch::set_num_threads(config.train.threads as i32);
    }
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
    // `auto` becomes what this machine computes in, written into the run's config below: a
    // resume computes as the run began.
    let (precision, why) = config.train.precision.resolve(device);
    config.train.precision = precision;
    observer.precision(precision, &why);
    // The data is opened (and every label file checked) before the run folder is made, so that
    // bad input leaves nothing behind.
    let frames = RunFrames::open(&config)?;
    observer.opened(frames.train.len(), frames.dedup);
    std::fs::create_dir_all(dir).map_err(|e| run_err(dir, e))?;
    let template = if resume {
        read_template(&run.template())?
    } else {
        let template = template_from(&*frames.train, 256)?;
        write_atomic(&run.config(), config.to_toml().as_bytes()).map_err(|e| run_err(&run.config(), e))?;
        let t = serde_json::to_string_pretty(&template).expect("JSON");
        write_atomic(&run.template(), t.as_bytes()).map_err(|e| run_err(&run.template(), e))?;
        let _ = std::fs::remove_file(run.metrics());
        template
    };

    // Stage 1: the centre network, and the centre error the pose network will meet.
    let (centre_net, mut centre_report, centre_seconds) =
        centre_stage(&run, &config, &*frames.train, device)?;
    observer.centred(&centre_report);

    // Stage 2: the pose network.
    let mut model = Model::new(&config, template.clone(), device)?;
    model.net.set_precision(precision, device);
    model.centre = centre_net;
    let params: Vec<Tensor> = model.named_params().into_iter().map(|(_, t)| t).collect();
    let names: Vec<String> = model.named_params().into_iter().map(|(n, _)| n).collect();
    let mut sgd = Sgd::new(&params, config.train.momentum, config.train.weight_decay);
    let mut start = 0usize;
    let mut elapsed_before = centre_seconds;
    if resume && run.checkpoint().exists() {
        let ck = Checkpoint::read(&run.checkpoint(), &names)?;
        let tensors: HashMap<String, Tensor> = ck.params.into_iter().collect();
        model.copy_in(&tensors, "", &run.checkpoint())?;
        tch::no_grad(|| {
            for ((_, m), b) in ck.momentum.iter().zip(&mut sgd.buffers) {
                b.copy_(m);
            }
        });
        start = ck.step;
        elapsed_before = ck.seconds;
        truncate_log(&run.metrics(), start)?;
    }
    let spec = batch_spec(&config, template);
    let val = HeldOut::build(&*frames.held_out, config.train.val_samples, &model.localiser(), &spec)?;
    centre_report.held_out_error = val.centre_error();
    write_centre_report(&run, &centre_report)?;
    let augment: Arc<dyn Augment> =
        Arc::new(Augmentation { config: config.augment, layout: config.model.joints });
    let jitter = if config.centre.jitter {
        CentreSource::Jittered {
            residuals: Arc::new(centre_report.residuals_mm.clone()),
            seed: config.train.seed,
        }
    } else {
        CentreSource::GroundTruth
    };
    let mut pipeline =
        Pipeline::start(frames.train.clone(), jitter, augment, spec, start as u64, config.train.workers, 2);
    let save_checkpoint = |model: &Model, step: usize, seconds: f64, sgd: &Sgd| -> Result<(), TrainError> {
        let params = model.named_params();
        let momentum =
            params.iter().zip(&sgd.buffers).map(|((n, _), b)| (n.clone(), b.shallow_clone())).collect();
        Checkpoint { step, seconds, params, momentum }.write(&run.checkpoint())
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
    let mut plan_clock: Option<Instant> = None;
    while step < config.train.steps && !stopped_by_budget {
        let c = &config.train;
        let lr = learning_rate(c, step);
        tch::manual_seed(step_seed(c.seed, step));
        let data = pipeline.next_batch()?;
        let batch = BatchTensors::new(&data, device, Kind::Float);
        let out = model.net.forward(&batch.input, true);
        let l = loss(&out, &batch, &config.model, &config.loss);
        let values = l.values();
        for (term, value) in values.named() {
            if !value.is_finite() {
                return Err(TrainError::NotFinite { step, term, value });
            }
        }
        Sgd::zero_grad(&params);
        l.objective.backward();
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
        // A run planned from its budget measures its speed, then fixes its steps and lr drops.
        if config.train.plan_from_minutes && config.train.minutes > 0.0 {
            if step == start + PLAN_WARMUP {
                plan_clock = Some(Instant::now());
            } else if step == start + PLAN_WARMUP + PLAN_STEPS {
                let per_step = plan_clock.map_or(1.0, |t| t.elapsed().as_secs_f64()) / PLAN_STEPS as f64;
                config.train.plan_steps(step, config.train.minutes * 60.0 - seconds, per_step);
                write_atomic(&run.config(), config.to_toml().as_bytes())
                    .map_err(|e| run_err(&run.config(), e))?;
                observer.started(step, config.train.steps);
            }
        }
        let c = &config.train;
        // The time budget ends the run after this step: it still gets its validation point
        // (the curve ends where training ended) and its checkpoint.
        stopped_by_budget = step < c.steps && out_of_time(c, seconds);
        if step.is_multiple_of(c.eval_every) || step == c.steps || stopped_by_budget {
            let train = window.0.divided(window.1.max(1) as f64);
            window = (LossValues::default(), 0);
            let scores = model.score(&val);
            observer.validated(step, scores.mean_mm);
            log_line(
                &run.metrics(),
                &serde_json::json!({
                    "step": step, "images": step * c.batch, "seconds": seconds, "lr": lr,
                    "train": train, "val": scores.loss, "val_mean_mm": scores.mean_mm,
                    "centres": val.strategy.name(), "precision": precision.name(),
                }),
            )?;
        }
        if step.is_multiple_of(c.checkpoint_every) || step == c.steps || stopped_by_budget {
            save_checkpoint(&model, step, seconds, &sgd)?;
        }
    }
    model.save_weights(&run.model())?;
    let session_seconds = t0.elapsed().as_secs_f64();
    let session_steps = step - start;
    let val_mean_mm = model.score(&val).mean_mm;
    Ok(TrainSummary {
        steps: step,
        session_steps,
        session_seconds,
        images_per_second: (session_steps * config.train.batch) as f64 / session_seconds.max(1e-9),
        val_mean_mm,
        stopped_by_budget,
        centre: centre_report,
        precision,
    })
}
