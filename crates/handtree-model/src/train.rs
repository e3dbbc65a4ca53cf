//! Training: the run directory, atomic checkpoints (weights, momentum buffers, step), the metrics
//! log, validation, the learning-rate schedule, a stop on non-finite losses, and `--resume`.
//!
//! Determinism: weights are initialised from the seed, batch k holds samples k*B.., and dropout
//! draws from libtorch's generator re-seeded from (seed, step) at every step, so a run resumed
//! from a checkpoint ends with exactly the weights of an uninterrupted run.

use std::collections::HashMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use handtree_core::{PalmTemplate, write_atomic};
use handtree_data::{FrameSource, NyuDir};
use tch::{Device, Kind, Tensor, nn};

use crate::batch::{BatchData, BatchTensors, SampleScratch};
use crate::config::{DataConfig, RunConfig};
use crate::loss::{LossValues, final_pose, loss};
use crate::network::TreeNet;
use crate::optimizer::Sgd;
use crate::pipeline::{
    Augment, Augmentation, BatchSpec, NoAugment, NyuDirSource, Pipeline, SampleSource, SynthSource,
    TrainSample, blank_sample, make_batch,
};

/// Files of a run directory.
#[derive(Debug, Clone)]
pub struct RunDir {
    /// The folder.
    pub dir: PathBuf,
}

impl RunDir {
    /// The run in `dir`.
    pub fn new(dir: &Path) -> Self {
        Self { dir: dir.to_path_buf() }
    }
    /// The resolved configuration.
    pub fn config(&self) -> PathBuf {
        self.dir.join("config.toml")
    }
    /// The last checkpoint (weights, momentum, step).
    pub fn checkpoint(&self) -> PathBuf {
        self.dir.join("checkpoint.safetensors")
    }
    /// The final weights (PyTorch names, no optimiser state).
    pub fn model(&self) -> PathBuf {
        self.dir.join("model.safetensors")
    }
    /// The metrics log, one JSON object per line.
    pub fn metrics(&self) -> PathBuf {
        self.dir.join("metrics.jsonl")
    }
    /// The palm template the quaternions are relative to.
    pub fn template(&self) -> PathBuf {
        self.dir.join("palm_template.json")
    }
    /// The validation points of the metrics log, in order (none if there is no log yet; a line
    /// that does not parse, as one cut by a kill, is skipped).
    pub fn metrics_points(&self) -> Vec<MetricsPoint> {
        std::fs::read_to_string(self.metrics())
            .map(|text| text.lines().filter_map(MetricsPoint::parse).collect())
            .unwrap_or_default()
    }
}

/// The fields of a metrics-log line that its readers use (the loss terms are in the log too).
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
pub struct MetricsPoint {
    /// Steps done.
    pub step: usize,
    /// Training images seen.
    pub images: usize,
    /// Training seconds so far, over all sessions of the run.
    pub seconds: f64,
    /// Held-out mean 3D error (mm); `None` if it was not finite.
    pub val_mean_mm: Option<f64>,
}

impl MetricsPoint {
    fn parse(line: &str) -> Option<Self> {
        serde_json::from_str(line).ok()
    }
}

/// Why training stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A loss term became NaN or infinite.
    #[error(
        "step {step}: loss term {term} is {value} (not finite); training stopped, the last checkpoint is kept"
    )]
    NotFinite {
        /// The step.
        step: usize,
        /// The term's name.
        term: &'static str,
        /// Its value.
        value: f64,
    },
    /// The run directory or its files are unusable.
    #[error("{0}")]
    Run(String),
    /// libtorch failed.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
}

fn run_err(path: &Path, what: impl std::fmt::Display) -> TrainError {
    TrainError::Run(format!("{}: {what}", path.display()))
}

/// Progress reports during training (the command line draws a progress bar from them).
pub trait Observer {
    /// Training starts at `step` of `total`.
    fn started(&mut self, _step: usize, _total: usize) {}
    /// A step finished.
    fn stepped(&mut self, _step: usize, _values: &LossValues) {}
    /// A validation finished.
    fn validated(&mut self, _step: usize, _mean_mm: f64) {}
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
}

/// The learning rate at `step`.
pub fn learning_rate(c: &crate::config::TrainConfig, step: usize) -> f64 {
    c.lr * c.lr_gamma.powi(c.lr_steps.iter().filter(|&&s| step >= s).count() as i32)
}

/// The per-step seed of libtorch's generator (dropout).
fn step_seed(seed: u64, step: usize) -> i64 {
    let mut r = handtree_core::Rng::stream(seed ^ 0xD80F_0D80, step as u64);
    (r.next_u64() >> 1) as i64
}

/// The held-out set in memory, in batches, with the ground truth.
pub struct Validation {
    /// The batches.
    pub batches: Vec<BatchData>,
}

/// Scores of a model on a held-out set.
#[derive(Debug, Clone)]
pub struct Scores {
    /// Mean 3D error (mm).
    pub mean_mm: f64,
    /// Loss terms averaged over the set.
    pub loss: LossValues,
    /// Per sample, per joint, the 3D error (mm), sample-major.
    pub errors_mm: Vec<f64>,
    /// Per sample, the predicted joints relative to the centre (mm), sample-major.
    pub predicted: Vec<[f64; 3]>,
}

/// The model being trained, with everything needed to save and restore it.
pub struct Model {
    /// Parameters.
    pub vs: nn::VarStore,
    /// The network.
    pub net: TreeNet,
    /// The configuration.
    pub config: RunConfig,
    /// The palm template (mm) and its normalised tensor `[4, 3]`.
    pub template: PalmTemplate,
    template_tensor: Tensor,
}

impl Model {
    /// A freshly initialised model (weights from the seed).
    pub fn new(config: &RunConfig, template: PalmTemplate, device: Device) -> Result<Self, TrainError> {
        tch::manual_seed(step_seed(config.train.seed, usize::MAX) ^ 0x5EED);
        let vs = nn::VarStore::new(device);
        let net = TreeNet::new(&vs.root(), &config.model).map_err(TrainError::Run)?;
        let half = config.model.cube_mm / 2.0;
        let flat: Vec<f64> = template.points.iter().flat_map(|p| p.map(|x| x / half)).collect();
        let template_tensor = Tensor::from_slice(&flat).view([4, 3]).to_kind(Kind::Float).to_device(device);
        Ok(Self { vs, net, config: config.clone(), template, template_tensor })
    }

    /// Loads a trained run (its config, template and final or last-checkpoint weights).
    pub fn load(run: &RunDir, device: Device) -> Result<Self, TrainError> {
        let text = std::fs::read_to_string(run.config()).map_err(|e| run_err(&run.config(), e))?;
        let config = RunConfig::from_toml(&text, &run.config().display().to_string())
            .map_err(|e| TrainError::Run(e.to_string()))?;
        let template = read_template(&run.template())?;
        let model = Self::new(&config, template, device)?;
        let weights = if run.model().is_file() { run.model() } else { run.checkpoint() };
        let tensors: HashMap<String, Tensor> =
            Tensor::read_safetensors(&weights).map_err(|e| run_err(&weights, e))?.into_iter().collect();
        let prefix = if weights == run.model() { "" } else { "model." };
        model.copy_in(&tensors, prefix, &weights)?;
        Ok(model)
    }

    fn named_params(&self) -> Vec<(String, Tensor)> {
        let mut v: Vec<(String, Tensor)> = self.vs.variables().into_iter().collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }

    fn copy_in(
        &self,
        tensors: &HashMap<String, Tensor>,
        prefix: &str,
        path: &Path,
    ) -> Result<(), TrainError> {
        tch::no_grad(|| {
            for (name, mut p) in self.named_params() {
                let t = tensors
                    .get(&format!("{prefix}{name}"))
                    .ok_or_else(|| run_err(path, format!("no tensor {prefix}{name}")))?;
                if t.size() != p.size() {
                    return Err(run_err(
                        path,
                        format!("{name}: shape {:?}, the model has {:?}", t.size(), p.size()),
                    ));
                }
                p.copy_(t);
            }
            Ok(())
        })
    }

    /// Predicted poses `[B, 21, 3]` (mm relative to the centre) and the loss, without gradients.
    pub fn evaluate(&self, batch: &BatchTensors) -> (Tensor, LossValues) {
        tch::no_grad(|| {
            let out = self.net.forward(&batch.input, false);
            let l = loss(&out, batch, &self.config.model, &self.config.loss);
            (final_pose(&out, &self.config.model, &self.template_tensor) * batch.half_cube, l.values())
        })
    }

    /// Predicted poses `[B, 21, 3]` (mm relative to the crop centre) for inputs `[B, 1, S, S]`.
    pub fn predict(&self, input: &Tensor) -> Tensor {
        tch::no_grad(|| {
            let out = self.net.forward(input, false);
            final_pose(&out, &self.config.model, &self.template_tensor) * (self.config.model.cube_mm / 2.0)
        })
    }

    /// Scores the model on a held-out set.
    pub fn score(&self, val: &Validation) -> Scores {
        let device = self.vs.device();
        let (mut errors, mut predicted, mut sum, mut n) =
            (Vec::new(), Vec::new(), LossValues::default(), 0usize);
        for b in &val.batches {
            let bt = BatchTensors::new(b, device, Kind::Float);
            let (pose, l) = self.evaluate(&bt);
            let pose: Vec<f32> =
                Vec::try_from(pose.to_device(Device::Cpu).flatten(0, -1)).expect("f32 poses");
            for (p, g) in pose.chunks_exact(3).zip(b.joints.chunks_exact(3)) {
                let d = [p[0] - g[0], p[1] - g[1], p[2] - g[2]].map(|x| x as f64);
                errors.push((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt());
                predicted.push([p[0] as f64, p[1] as f64, p[2] as f64]);
            }
            sum.add_scaled(&l, b.size as f64);
            n += b.size;
        }
        let mean_mm = errors.iter().sum::<f64>() / errors.len().max(1) as f64;
        Scores { mean_mm, loss: sum.divided(n.max(1) as f64), errors_mm: errors, predicted }
    }

    /// Writes the weights alone (PyTorch names), atomically.
    pub fn save_weights(&self, path: &Path) -> Result<(), TrainError> {
        let params = self.named_params();
        write_tensors_atomic(path, &params)
    }
}

fn read_template(path: &Path) -> Result<PalmTemplate, TrainError> {
    let text = std::fs::read_to_string(path).map_err(|e| run_err(path, e))?;
    serde_json::from_str(&text).map_err(|e| run_err(path, e))
}

fn write_tensors_atomic(path: &Path, tensors: &[(String, Tensor)]) -> Result<(), TrainError> {
    let tmp = path.with_extension(format!("tmp{}", std::process::id()));
    Tensor::write_safetensors(tensors, &tmp).map_err(|e| run_err(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| run_err(path, e))
}

/// Everything a run reads samples from.
enum Sources {
    Synth { train: Arc<SynthSource>, val: Arc<SynthSource> },
    Nyu { train: Arc<NyuDirSource>, val: Arc<NyuDirSource> },
}

impl Sources {
    fn new(config: &RunConfig) -> Result<Self, TrainError> {
        let spec = config.model.crop_spec();
        Ok(match &config.data {
            DataConfig::Synth { synth, repeat } => Sources::Synth {
                train: Arc::new(SynthSource::train(synth.clone(), config.train.seed, spec, *repeat)),
                val: Arc::new(SynthSource::test(synth.clone(), config.train.seed, spec)),
            },
            DataConfig::NyuDir { train, val } => {
                let open = |p: &Path| NyuDir::open(p, 0).map_err(|e| TrainError::Run(e.to_string()));
                Sources::Nyu {
                    train: Arc::new(NyuDirSource { dir: open(train)?, spec }),
                    val: Arc::new(NyuDirSource { dir: open(val)?, spec }),
                }
            }
        })
    }
}

/// The palm template from the first samples of a source.
fn template_from<S: SampleSource>(
    source: &S,
    spec: handtree_core::CropSpec,
    n: usize,
) -> Result<PalmTemplate, TrainError> {
    let mut worker = source.worker();
    let mut sample: TrainSample = blank_sample(spec);
    let mut palms = Vec::with_capacity(n);
    for i in 0..n as u64 {
        source.sample(&mut worker, i, &mut sample).map_err(TrainError::Run)?;
        palms.push(handtree_core::palm_of(&sample.joints));
    }
    Ok(PalmTemplate::mean_of(&palms))
}

/// The held-out set of a source: its first `n` samples, in batches of up to 64.
fn validation_of<S: SampleSource>(source: &S, spec: &BatchSpec, n: usize) -> Result<Validation, TrainError> {
    let mut worker = source.worker();
    let mut sample = blank_sample(spec.crop);
    let mut scratch = SampleScratch::default();
    let batches = (0..n)
        .step_by(64)
        .map(|first| {
            let size = 64.min(n - first);
            make_batch(source, &mut worker, &NoAugment, spec, first as u64, size, &mut sample, &mut scratch)
        })
        .collect::<Result<Vec<_>, String>>()
        .map_err(TrainError::Run)?;
    Ok(Validation { batches })
}

/// The held-out set a run is validated on (the synthetic test stream, or the val folder).
pub fn held_out(config: &RunConfig, template: &PalmTemplate, n: usize) -> Result<Validation, TrainError> {
    let spec = batch_spec(config, *template);
    match Sources::new(config)? {
        Sources::Synth { val, .. } => validation_of(&*val, &spec, n),
        Sources::Nyu { val, .. } => validation_of(&*val, &spec, n),
    }
}

/// The first `n` training samples (no augmentation), e.g. to measure how well a run fits them.
pub fn training_samples(
    config: &RunConfig,
    template: &PalmTemplate,
    n: usize,
) -> Result<Validation, TrainError> {
    let spec = batch_spec(config, *template);
    match Sources::new(config)? {
        Sources::Synth { train, .. } => validation_of(&*train, &spec, n),
        Sources::Nyu { train, .. } => validation_of(&*train, &spec, n),
    }
}

fn batch_spec(config: &RunConfig, template: PalmTemplate) -> BatchSpec {
    BatchSpec {
        batch: config.train.batch,
        crop: config.model.crop_spec(),
        dynamics: config.loss.dynamics_params,
        template,
    }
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

/// Trains (or, with `resume`, continues) the run in `dir` with `config` (its augmentation
/// applies to the training samples).
pub fn train(
    dir: &Path,
    config: &RunConfig,
    resume: bool,
    device: Device,
    observer: &mut dyn Observer,
) -> Result<TrainSummary, TrainError> {
    let run = RunDir::new(dir);
    let c = &config.train;
    if c.threads > 0 {
        tch::set_num_threads(c.threads as i32);
    }
    std::fs::create_dir_all(dir).map_err(|e| run_err(dir, e))?;
    let sources = Sources::new(config)?;
    let spec_crop = config.model.crop_spec();
    let (config, template) = if resume {
        let text = std::fs::read_to_string(run.config())
            .map_err(|e| run_err(&run.config(), format!("cannot resume: {e}")))?;
        let saved = RunConfig::from_toml(&text, &run.config().display().to_string())
            .map_err(|e| TrainError::Run(e.to_string()))?;
        (saved, read_template(&run.template())?)
    } else {
        if run.checkpoint().exists() {
            return Err(run_err(
                dir,
                "already holds a run; pass --resume to continue it or choose another folder",
            ));
        }
        let template = match &sources {
            Sources::Synth { train, .. } => template_from(&**train, spec_crop, 256)?,
            Sources::Nyu { train, .. } => template_from(&**train, spec_crop, 256.min(train.dir.len()))?,
        };
        write_atomic(&run.config(), config.to_toml().as_bytes()).map_err(|e| run_err(&run.config(), e))?;
        let t = serde_json::to_string_pretty(&template).expect("JSON");
        write_atomic(&run.template(), t.as_bytes()).map_err(|e| run_err(&run.template(), e))?;
        let _ = std::fs::remove_file(run.metrics());
        (config.clone(), template)
    };
    let c = &config.train;
    let model = Model::new(&config, template, device)?;
    let params: Vec<Tensor> = model.named_params().into_iter().map(|(_, t)| t).collect();
    let mut sgd = Sgd::new(&params, c.momentum, c.weight_decay);
    let mut start = 0usize;
    let mut elapsed_before = 0.0f64;
    if resume && run.checkpoint().exists() {
        let path = run.checkpoint();
        let tensors: HashMap<String, Tensor> =
            Tensor::read_safetensors(&path).map_err(|e| run_err(&path, e))?.into_iter().collect();
        model.copy_in(&tensors, "model.", &path)?;
        tch::no_grad(|| -> Result<(), TrainError> {
            for ((name, _), b) in model.named_params().iter().zip(&mut sgd.buffers) {
                let t = tensors
                    .get(&format!("sgd.{name}"))
                    .ok_or_else(|| run_err(&path, format!("no momentum for {name}")))?;
                b.copy_(t);
            }
            Ok(())
        })?;
        let meta = |k: &str| {
            tensors.get(k).map(|t| t.double_value(&[0])).ok_or_else(|| run_err(&path, format!("no {k}")))
        };
        start = meta("meta.step")? as usize;
        elapsed_before = meta("meta.seconds")?;
        truncate_log(&run.metrics(), start)?;
    }
    let spec = batch_spec(&config, template);
    let augment: Arc<dyn Augment> = Arc::new(Augmentation(config.augment));
    let val = match &sources {
        Sources::Synth { val, .. } => validation_of(&**val, &spec, c.val_samples)?,
        Sources::Nyu { val, .. } => validation_of(&**val, &spec, c.val_samples.min(val.dir.len()))?,
    };
    let mut pipeline = match &sources {
        Sources::Synth { train, .. } => {
            Pipeline::start(train.clone(), augment, spec, start as u64, c.workers, 2)
        }
        Sources::Nyu { train, .. } => {
            Pipeline::start(train.clone(), augment, spec, start as u64, c.workers, 2)
        }
    };
    let save_checkpoint = |step: usize, seconds: f64, sgd: &Sgd| -> Result<(), TrainError> {
        let mut tensors: Vec<(String, Tensor)> =
            model.named_params().into_iter().map(|(n, t)| (format!("model.{n}"), t)).collect();
        for ((name, _), b) in model.named_params().iter().zip(&sgd.buffers) {
            tensors.push((format!("sgd.{name}"), b.shallow_clone()));
        }
        tensors.push(("meta.step".into(), Tensor::from_slice(&[step as f64])));
        tensors.push(("meta.seconds".into(), Tensor::from_slice(&[seconds])));
        write_tensors_atomic(&run.checkpoint(), &tensors)
    };
    observer.started(start, c.steps);
    let t0 = Instant::now();
    let mut step = start;
    let out_of_time = |seconds: f64| c.minutes > 0.0 && seconds >= c.minutes * 60.0;
    // A resumed run whose budget was already spent trains no further.
    let mut stopped_by_budget = step < c.steps && out_of_time(elapsed_before);
    let mut window = (LossValues::default(), 0usize);
    while step < c.steps && !stopped_by_budget {
        let lr = learning_rate(c, step);
        tch::manual_seed(step_seed(c.seed, step));
        let data = pipeline.next_batch().map_err(TrainError::Run)?;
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
        // The time budget ends the run after this step: it still gets its validation point
        // (the curve ends where training ended) and its checkpoint.
        stopped_by_budget = step < c.steps && out_of_time(seconds);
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
                }),
            )?;
        }
        if step.is_multiple_of(c.checkpoint_every) || step == c.steps || stopped_by_budget {
            save_checkpoint(step, seconds, &sgd)?;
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
        images_per_second: (session_steps * c.batch) as f64 / session_seconds.max(1e-9),
        val_mean_mm,
        stopped_by_budget,
    })
}
