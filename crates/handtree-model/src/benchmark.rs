//! Timings behind `handtree bench`: training steps (with the full constrained loss, or a plain
//! squared error to compare with the PyTorch reference script), the whole training pipeline
//! (data workers included) and batch-1 inference. Each returns per-repeat milliseconds.

use std::sync::Arc;
use std::time::Instant;

use handtree_core::PalmTemplate;
use tch::{Device, Kind, Tensor, nn};

use crate::batch::{BatchData, BatchTensors, SampleScratch};
use crate::config::{DataConfig, RunConfig};
use crate::error::TrainError;
use crate::loss::loss;
use crate::network::{Outputs, TreeNet};
use crate::optimizer::Sgd;
use crate::pipeline::{Augment, Augmentation, BatchSpec, Pipeline, Shard, make_batch};
use handtree_data::{CentreSource, LabelledFrames, Sample, SynthFrames};

fn template() -> PalmTemplate {
    PalmTemplate::mean_of(&[vec![[0.0, 0.0, 0.0], [24.0, 22.0, 8.0], [26.0, 82.0, 0.0], [-27.0, 70.0, 0.0]]])
}

fn synth_frames(config: &RunConfig) -> SynthFrames {
    let synth = match &config.data {
        DataConfig::Synth { synth, .. } => synth.clone(),
        DataConfig::Dataset { .. } => handtree_data::SynthConfig::default(),
    };
    SynthFrames::train(synth, config.train.seed, 0)
}

/// The training crops' centres in the benchmarks: the palm centre jittered by a typical
/// refined-centre error (the cost of the draw is what matters here, not the offsets).
fn bench_centres() -> CentreSource {
    CentreSource::Jittered { residuals: Arc::new(vec![[4.0, -3.0, 6.0], [-5.0, 2.0, -4.0]]), seed: 1 }
}

fn spec(config: &RunConfig) -> BatchSpec {
    crate::held_out::batch_spec(config, template())
}

/// A fresh network of `config` computing in its training precision (resolved on `device`).
fn network(config: &RunConfig, device: Device) -> (nn::VarStore, TreeNet) {
    let vs = nn::VarStore::new(device);
    let mut net = TreeNet::new(&vs.root(), &config.model).expect("a valid model");
    net.set_precision(config.train.precision.resolve(device).0, config.train.conv_layout, device);
    (vs, net)
}

/// Real batches of synthetic hands, made once (so that step timings exclude the data).
pub fn sample_batches(config: &RunConfig, n: usize) -> Vec<BatchData> {
    let frames = synth_frames(config);
    let spec = spec(config);
    let centres = bench_centres();
    let (mut r, mut s, mut sc) = (frames.reader(), Sample::blank(spec.crop), SampleScratch::default());
    (0..n as u64)
        .map(|k| {
            make_batch(
                &frames,
                &mut *r,
                &centres,
                &crate::pipeline::NoAugment,
                &spec,
                k * spec.batch as u64,
                spec.batch,
                &mut s,
                &mut sc,
            )
            .expect("synthetic batch")
        })
        .collect()
}

/// The parameters of `vs` and their optimiser, as training makes it (`train.decay_biases`).
fn optimiser(vs: &nn::VarStore, config: &RunConfig) -> (Vec<Tensor>, Sgd) {
    let named: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    let params = named.iter().map(|(_, t)| t.shallow_clone()).collect();
    let t = &config.train;
    (params, Sgd::for_named(&named, t.momentum, t.weight_decay, t.decay_biases))
}

/// The PyTorch reference's objective: the squared error of the global pose (half-cube units)
/// summed over joints, averaged over the batch.
fn squared_error(out: &Outputs, b: &BatchTensors) -> Tensor {
    let g = out.global.as_ref().expect("the reference times models with a global pose");
    (g - b.joints.flatten(1, -1) / b.half_cube).square().sum(Kind::Float) / b.joints.size()[0] as f64
}

/// The phases of [`train_steps`]' squared-error step, in their order.
pub const STEP_PHASES: [&str; 5] = ["forward", "loss", "zero", "backward", "step"];

/// Milliseconds of each phase of each of `repeats` squared-error training steps (the step
/// [`train_steps`] times with `simple_loss`), by [`STEP_PHASES`], and of each whole step: where
/// a step's time goes, to compare with `scripts/reference_pytorch.py --phases`. Each phase ends
/// by reading a value, so that its work is done when its clock stops.
pub fn train_step_phases(config: &RunConfig, device: Device, repeats: usize) -> ([Vec<f64>; 5], Vec<f64>) {
    let batches: Vec<BatchTensors> =
        sample_batches(config, 4).iter().map(|b| BatchTensors::new(b, device, Kind::Float)).collect();
    let (vs, net) = network(config, device);
    let (params, mut sgd) = optimiser(&vs, config);
    let (mut phases, mut totals): ([Vec<f64>; 5], Vec<f64>) = Default::default();
    for i in 0..repeats + 3 {
        let b = &batches[i % batches.len()];
        let mut marks = [Instant::now(); 6];
        let out = net.forward(&b.input, true);
        let _ =
            out.global.as_ref().expect("the reference times models with a global pose").double_value(&[0, 0]);
        marks[1] = Instant::now();
        let objective = squared_error(&out, b);
        let _ = objective.double_value(&[]);
        marks[2] = Instant::now();
        Sgd::zero_grad(&params);
        marks[3] = Instant::now();
        out.backward(&objective);
        marks[4] = Instant::now();
        sgd.step(&params, 1e-4, 1.0);
        marks[5] = Instant::now();
        if i >= 3 {
            for (k, phase) in phases.iter_mut().enumerate() {
                phase.push((marks[k + 1] - marks[k]).as_secs_f64() * 1e3);
            }
            totals.push((marks[5] - marks[0]).as_secs_f64() * 1e3);
        }
    }
    (phases, totals)
}

/// Milliseconds of each of `repeats` training steps (forward, loss, backward, SGD) on
/// pre-made batches, in the config's training precision; `simple_loss` replaces the
/// constrained loss by the summed squared error of the global pose (what the PyTorch reference
/// times).
pub fn train_steps(config: &RunConfig, device: Device, repeats: usize, simple_loss: bool) -> Vec<f64> {
    let batches: Vec<BatchTensors> =
        sample_batches(config, 4).iter().map(|b| BatchTensors::new(b, device, Kind::Float)).collect();
    let (vs, net) = network(config, device);
    let (params, mut sgd) = optimiser(&vs, config);
    let mut times = Vec::with_capacity(repeats);
    for i in 0..repeats + 3 {
        let b = &batches[i % batches.len()];
        let t = Instant::now();
        let out = net.forward(&b.input, true);
        let objective = if simple_loss {
            squared_error(&out, b)
        } else {
            loss(&out, b, &config.model, &config.loss).objective
        };
        Sgd::zero_grad(&params);
        out.backward(&objective);
        sgd.step(&params, 1e-4, 1.0);
        let _ = objective.double_value(&[]);
        if i >= 3 {
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    times
}

/// Images per second of `steps` training steps (the config's precision) fed by the real
/// pipeline (workers rendering, or reading the dataset folder the config names, and augmenting
/// on their threads), after 3 warm-up steps.
pub fn pipeline_images_per_second(
    config: &RunConfig,
    device: Device,
    steps: usize,
) -> Result<f64, TrainError> {
    let mut pipeline = bench_pipeline(config)?;
    let (vs, net) = network(config, device);
    let (params, mut sgd) = optimiser(&vs, config);
    images_per_second(steps, config.train.batch, || {
        let data = pipeline.next_batch()?;
        let b = BatchTensors::new(&data, device, Kind::Float);
        let out = net.forward(&b.input, true);
        let l = loss(&out, &b, &config.model, &config.loss);
        Sgd::zero_grad(&params);
        out.backward(&l.objective);
        sgd.step(&params, 1e-4, 1.0);
        let _ = l.values();
        Ok(())
    })
}

/// Images per second of `batches` calls of `batch_step` (each one batch of `batch` images),
/// timed after 3 warm-up calls.
fn images_per_second(
    batches: usize,
    batch: usize,
    mut batch_step: impl FnMut() -> Result<(), TrainError>,
) -> Result<f64, TrainError> {
    for _ in 0..3 {
        batch_step()?;
    }
    let start = Instant::now();
    for _ in 0..batches {
        batch_step()?;
    }
    Ok((batches * batch) as f64 / start.elapsed().as_secs_f64())
}

/// The training pipeline of `config` (its frames, augmentation and workers) on the benchmarks'
/// jittered centres.
fn bench_pipeline(config: &RunConfig) -> Result<Pipeline, TrainError> {
    let augment: Arc<dyn Augment> =
        Arc::new(Augmentation { config: config.augment, layout: config.model.joints });
    let frames: Arc<dyn LabelledFrames> = match &config.data {
        DataConfig::Synth { .. } => Arc::new(synth_frames(config)),
        DataConfig::Dataset { .. } => crate::sources::RunFrames::open(config)?.train,
    };
    Ok(Pipeline::start(
        frames,
        bench_centres(),
        augment,
        spec(config),
        0,
        config.train.workers,
        2,
        Shard::WHOLE,
    ))
}

/// Images per second the data pipeline of `config` makes with no training step to feed (its
/// workers alone on the machine): what it could feed a step that cost nothing. Set against the
/// step alone and the two together ([`pipeline_images_per_second`]) it says which of them
/// bounds training.
pub fn pipeline_alone_images_per_second(config: &RunConfig, batches: usize) -> Result<f64, TrainError> {
    let mut pipeline = bench_pipeline(config)?;
    images_per_second(batches, config.train.batch, || Ok(pipeline.next_batch().map(drop)?))
}

/// Milliseconds of each of `repeats` batch-1 forward passes (evaluation mode, no gradients).
pub fn inference_latency(config: &RunConfig, device: Device, repeats: usize) -> Vec<f64> {
    let vs = nn::VarStore::new(device);
    let net = TreeNet::new(&vs.root(), &config.model).expect("a valid model");
    let s = config.model.input_size as i64;
    let x = Tensor::randn([1, 1, s, s], (Kind::Float, device));
    let mut times = Vec::with_capacity(repeats);
    tch::no_grad(|| {
        for i in 0..repeats + 5 {
            let t = Instant::now();
            let out = net.forward(&x, false);
            let g = out.global.or_else(|| out.local.into_iter().flatten().next()).expect("an output");
            let _ = g.double_value(&[0, 0]);
            if i >= 5 {
                times.push(t.elapsed().as_secs_f64() * 1e3);
            }
        }
    });
    times
}

/// Milliseconds of each of `repeats` batch-1 forward passes of the same network (random weights)
/// in ONNX Runtime with `threads` intra-op threads: the inference graph (`Heads::Pose`, what
/// `predict` runs) or the whole graph (`Heads::All`, for the difference); `int8`: the int8
/// graph, calibrated on one batch of synthetic crops.
pub fn ort_inference_latency(
    config: &RunConfig,
    threads: usize,
    repeats: usize,
    int8: bool,
    heads: crate::network::Heads,
) -> Result<Vec<f64>, crate::onnx_engine::EngineError> {
    use crate::onnx::Mode;
    use crate::onnx_engine::{OrtNet, calibrate, export_as};
    let vs = nn::VarStore::new(Device::Cpu);
    let net = TreeNet::new(&vs.root(), &config.model).expect("a valid model");
    let mode = if int8 {
        Mode::Int8(calibrate(&net, &sample_batches(config, 1)[0].input, heads)?)
    } else {
        Mode::Float
    };
    let ort = OrtNet::from_bytes(&export_as(&net, mode, heads), config.model.input_size as i64, threads)?;
    let s = config.model.input_size;
    let x: Vec<f32> = (0..s * s).map(|i| ((i * 7919) % 997) as f32 / 997.0 - 0.5).collect();
    let mut times = Vec::with_capacity(repeats);
    for i in 0..repeats + 5 {
        let t = Instant::now();
        let out = ort.run(&x, 1)?;
        let g = out.global.or_else(|| out.local.into_iter().flatten().next()).expect("an output");
        let _ = g.double_value(&[0, 0]);
        if i >= 5 {
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    Ok(times)
}

/// The median of `v`.
pub fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    if s.is_empty() {
        f64::NAN
    } else if s.len() % 2 == 1 {
        s[s.len() / 2]
    } else {
        0.5 * (s[s.len() / 2 - 1] + s[s.len() / 2])
    }
}

/// An empty CPU parameter store (to build a network whose structure is to be described).
pub fn var_store() -> nn::VarStore {
    nn::VarStore::new(Device::Cpu)
}
