//! The training data pipeline: worker threads that draw samples (synthetic hands or frames of
//! a dataset folder), crop them, run the augmentation hook and fill whole batches, ahead of the
//! model. Batch k always holds samples k*B .. k*B+B-1, whichever worker made it, so training is
//! deterministic for any number of workers and can restart at any batch.

use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use handtree_core::finger_dynamics::DynamicsParams;
use handtree_core::{
    Crop, CropSpec, CropTransform, DepthImage, JOINT_COUNT, JointMap, PalmTemplate, palm_centre,
};
use handtree_data::augment::AugmentConfig;
use handtree_data::synth::TEST_STREAM_SALT;
use handtree_data::{FrameSource, NyuDir, PngScratch, SynthConfig, Synthesizer};

use crate::batch::{BatchData, SampleScratch, write_sample};

/// One training sample before batching: its crop and canonical joints (camera mm).
#[derive(Debug, Clone)]
pub struct TrainSample {
    /// The crop around the hand centre.
    pub crop: Crop,
    /// The 21 canonical joints, camera mm.
    pub joints: [[f64; 3]; JOINT_COUNT],
}

/// A transformation of training samples (augmentation), applied on the workers. `index` is the
/// sample's position in the stream, for deterministic randomness.
pub trait Augment: Send + Sync {
    /// Changes `sample` in place.
    fn apply(&self, sample: &mut TrainSample, index: u64);
}

/// No augmentation.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoAugment;

impl Augment for NoAugment {
    fn apply(&self, _: &mut TrainSample, _: u64) {}
}

/// The configured augmentation of `handtree_data::augment`, with randomness drawn from
/// (its seed, the sample's index).
#[derive(Debug, Clone, Copy)]
pub struct Augmentation(pub AugmentConfig);

impl Augment for Augmentation {
    fn apply(&self, sample: &mut TrainSample, index: u64) {
        if self.0.mode != handtree_data::augment::AugmentMode::Off {
            let mut rng = handtree_core::Rng::stream(self.0.seed, index);
            handtree_data::augment::augment(&self.0, &mut sample.crop, &mut sample.joints, &mut rng);
        }
    }
}

/// Where samples come from. Implementations hold the shared, read-only part; each worker keeps
/// its own mutable state (renderer, decode buffers).
pub trait SampleSource: Send + Sync + 'static {
    /// Per-worker state.
    type Worker: Send;
    /// A new worker state.
    fn worker(&self) -> Self::Worker;
    /// Fills `out` with sample `index`.
    fn sample(&self, worker: &mut Self::Worker, index: u64, out: &mut TrainSample) -> Result<(), String>;
}

/// The synthetic stream of `seed` (training) or the fixed test stream (`test = true`), cropped
/// around the palm centre.
#[derive(Debug, Clone)]
pub struct SynthSource {
    /// The distribution.
    pub config: SynthConfig,
    /// The stream's seed.
    pub seed: u64,
    /// The crop.
    pub spec: CropSpec,
    /// Cycle the first `repeat` samples (0: endless).
    pub repeat: u64,
}

impl SynthSource {
    /// The training stream of `seed` (cycling its first `repeat` samples unless 0).
    pub fn train(config: SynthConfig, seed: u64, spec: CropSpec, repeat: usize) -> Self {
        Self { config, seed, spec, repeat: repeat as u64 }
    }

    /// The fixed held-out stream of `seed` (the same frames `handtree synth` writes to test/).
    pub fn test(config: SynthConfig, seed: u64, spec: CropSpec) -> Self {
        Self { config, seed: seed ^ TEST_STREAM_SALT, spec, repeat: 0 }
    }
}

impl SampleSource for SynthSource {
    type Worker = Synthesizer;
    fn worker(&self) -> Synthesizer {
        Synthesizer::new(self.config.clone())
    }
    fn sample(&self, synth: &mut Synthesizer, index: u64, out: &mut TrainSample) -> Result<(), String> {
        let index = if self.repeat > 0 { index % self.repeat } else { index };
        let s = synth.generate(self.seed, index);
        let t = CropTransform::new(self.config.camera, palm_centre(&s.joints), self.spec)
            .map_err(|e| e.to_string())?;
        out.crop.fill(synth.depth(), t);
        out.joints = s.joints;
        Ok(())
    }
}

/// Frames of an NYU-format folder (NYU's 36 joints or the canonical 21), cycled, cropped around
/// the palm centre of their labels.
#[derive(Debug, Clone)]
pub struct NyuDirSource {
    /// The folder.
    pub dir: NyuDir,
    /// The crop.
    pub spec: CropSpec,
}

impl SampleSource for NyuDirSource {
    type Worker = (PngScratch, DepthImage);
    fn worker(&self) -> Self::Worker {
        (PngScratch::default(), DepthImage::zeros(0, 0))
    }
    fn sample(
        &self,
        (scratch, depth): &mut Self::Worker,
        index: u64,
        out: &mut TrainSample,
    ) -> Result<(), String> {
        let i = (index % self.dir.len() as u64) as usize;
        let path = self.dir.depth_path(i);
        let bytes = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        handtree_data::decode_depth_png(&bytes, handtree_data::DepthPng::NyuRgb8, &path, depth, scratch)
            .map_err(|e| e.to_string())?;
        let map: JointMap = self.dir.layout();
        let labelled = map.to_canonical(&self.dir.joints(i));
        let mut joints = [[0.0; 3]; JOINT_COUNT];
        for (j, p) in labelled.into_iter().enumerate() {
            joints[j] = p.ok_or_else(|| {
                format!("{}: layout {} lacks canonical joint {j}", path.display(), map.name)
            })?;
        }
        let t = CropTransform::new(self.dir.camera(), palm_centre(&joints), self.spec)
            .map_err(|e| e.to_string())?;
        out.crop.fill(depth, t);
        out.joints = joints;
        Ok(())
    }
}

/// What the workers need to turn samples into batches.
#[derive(Debug, Clone)]
pub struct BatchSpec {
    /// Samples per batch.
    pub batch: usize,
    /// The crop.
    pub crop: CropSpec,
    /// Dynamics thresholds (targets are computed on the workers).
    pub dynamics: DynamicsParams,
    /// The palm template (quaternion targets).
    pub template: PalmTemplate,
}

/// Fills a batch with samples `first .. first + size` of a source, on the calling thread.
#[allow(clippy::too_many_arguments)]
pub fn make_batch<S: SampleSource>(
    source: &S,
    worker: &mut S::Worker,
    augment: &dyn Augment,
    spec: &BatchSpec,
    first: u64,
    size: usize,
    sample: &mut TrainSample,
    scratch: &mut SampleScratch,
) -> Result<BatchData, String> {
    let mut batch = BatchData::new(size, spec.crop.size, spec.crop.cube_mm);
    for b in 0..size {
        let index = first + b as u64;
        source.sample(worker, index, sample)?;
        augment.apply(sample, index);
        write_sample(&mut batch, b, &sample.crop, &sample.joints, &spec.dynamics, &spec.template, scratch);
    }
    Ok(batch)
}

/// An empty sample of the right crop size, to be filled by a source.
pub fn blank_sample(spec: CropSpec) -> TrainSample {
    let t = CropTransform::new(handtree_core::CameraIntrinsics::NYU, [0.0, 0.0, 500.0], spec)
        .expect("a valid centre");
    TrainSample { crop: Crop::new(&DepthImage::zeros(1, 1), t), joints: [[0.0; 3]; JOINT_COUNT] }
}

/// Worker threads producing batches `start, start + 1, ...` in order.
pub struct Pipeline {
    receivers: Vec<Receiver<Result<BatchData, String>>>,
    handles: Vec<JoinHandle<()>>,
    next: u64,
}

impl Pipeline {
    /// Starts `workers` threads (at least one) that fill batches from `start` on, each keeping at
    /// most `prefetch` batches ready.
    pub fn start<S: SampleSource>(
        source: Arc<S>,
        augment: Arc<dyn Augment>,
        spec: BatchSpec,
        start: u64,
        workers: usize,
        prefetch: usize,
    ) -> Self {
        let workers = workers.max(1) as u64;
        let mut receivers = Vec::new();
        let mut handles = Vec::new();
        for w in 0..workers {
            let (tx, rx): (SyncSender<_>, _) = sync_channel(prefetch.max(1));
            let (source, augment, spec) = (source.clone(), augment.clone(), spec.clone());
            handles.push(std::thread::spawn(move || {
                let mut worker = source.worker();
                let mut sample = blank_sample(spec.crop);
                let mut scratch = SampleScratch::default();
                let mut k = start + w;
                loop {
                    let first = k * spec.batch as u64;
                    let batch = make_batch(
                        &*source,
                        &mut worker,
                        &*augment,
                        &spec,
                        first,
                        spec.batch,
                        &mut sample,
                        &mut scratch,
                    );
                    let failed = batch.is_err();
                    if tx.send(batch).is_err() || failed {
                        return; // the consumer is gone, or the error has been handed over
                    }
                    k += workers;
                }
            }));
            receivers.push(rx);
        }
        Self { receivers, handles, next: start }
    }

    /// The next batch, in order.
    pub fn next_batch(&mut self) -> Result<BatchData, String> {
        let w = (self.next % self.receivers.len() as u64) as usize;
        self.next += 1;
        self.receivers[w].recv().map_err(|_| "a data worker stopped".to_string())?
    }
}

impl Drop for Pipeline {
    fn drop(&mut self) {
        // Closing the channels makes every worker's next send fail, so the threads end.
        self.receivers.clear();
        for h in self.handles.drain(..) {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> BatchSpec {
        let crop = CropSpec { cube_mm: 300.0, size: 32 };
        let template = PalmTemplate::mean_of(&[[
            [0.0, 0.0, 0.0],
            [24.0, 22.0, 8.0],
            [26.0, 82.0, 0.0],
            [-27.0, 70.0, 0.0],
        ]]);
        BatchSpec { batch: 3, crop, dynamics: DynamicsParams::default(), template }
    }

    /// Batches are the same for any number of workers and any start.
    #[test]
    fn batches_do_not_depend_on_workers_or_start() {
        let source = Arc::new(SynthSource::train(SynthConfig::default(), 5, spec().crop, 0));
        let take = |workers: usize, start: u64, n: usize| {
            let mut p = Pipeline::start(source.clone(), Arc::new(NoAugment), spec(), start, workers, 2);
            (0..n).map(|_| p.next_batch().unwrap()).collect::<Vec<_>>()
        };
        let one = take(1, 0, 4);
        let three = take(3, 0, 4);
        assert_eq!(one, three);
        assert_eq!(take(2, 2, 2), one[2..].to_vec());
    }
}
