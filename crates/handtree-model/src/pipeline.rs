//! The training data pipeline: worker threads that draw samples (synthetic hands or frames of
//! a dataset folder), crop them, run the augmentation hook and fill whole batches, ahead of the
//! model. Batch k always holds samples k*B .. k*B+B-1, whichever worker made it, so training is
//! deterministic for any number of workers and can restart at any batch.

use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use handtree_core::finger_dynamics::DynamicsParams;
use handtree_core::{CropRoll, CropSpec, JointLayout, PalmTemplate};
use handtree_data::augment::AugmentConfig;
use handtree_data::{CentreSource, FrameReader, LabelledFrames, Sample, SourceError};

use crate::batch::{BatchData, SampleScratch, write_sample};

/// A transformation of training samples (augmentation), applied on the workers. `index` is the
/// sample's position in the stream, for deterministic randomness.
pub trait Augment: Send + Sync {
    /// Changes `sample` in place.
    fn apply(&self, sample: &mut Sample, index: u64);
}

/// No augmentation.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoAugment;

impl Augment for NoAugment {
    fn apply(&self, _: &mut Sample, _: u64) {}
}

/// The configured augmentation of `handtree_data::augment` on labels in `layout`, with
/// randomness drawn from (its seed, the sample's index).
#[derive(Debug, Clone, Copy)]
pub struct Augmentation {
    /// What to do.
    pub config: AugmentConfig,
    /// The samples' joint layout.
    pub layout: JointLayout,
}

impl Augment for Augmentation {
    fn apply(&self, sample: &mut Sample, index: u64) {
        if self.config.mode != handtree_data::augment::AugmentMode::Off {
            let mut rng = handtree_core::Rng::stream(self.config.seed, index);
            let layout = self.layout.hand();
            handtree_data::augment::augment(
                &self.config,
                &mut sample.crop,
                layout,
                &mut sample.joints,
                &mut rng,
            );
        }
    }
}

/// Why the pipeline produced no batch.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// A frame could not be read or turned into a sample.
    #[error(transparent)]
    Source(#[from] SourceError),
    /// A worker thread ended without handing over a batch.
    #[error("a data worker stopped")]
    Stopped,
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
    /// The joints the template covers (`ModelConfig::viewpoint_joints`).
    pub viewpoint: Vec<usize>,
    /// The joint layout of the labels (the frames' and the network's).
    pub layout: JointLayout,
    /// How crops are turned in their plane (after the augmentation, as at inference).
    pub roll: CropRoll,
}

/// Which part of every batch a process makes: in data-parallel training, rank `rank` of
/// `world` takes samples `rank * B / world .. (rank + 1) * B / world` of each batch of B, so
/// that the ranks' shares together are the one-process batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// This process's rank.
    pub rank: usize,
    /// Processes sharing each batch.
    pub world: usize,
}

impl Shard {
    /// The whole batch (one process).
    pub const WHOLE: Shard = Shard { rank: 0, world: 1 };

    /// The positions of this shard's samples within a batch of `batch`.
    pub fn range(&self, batch: usize) -> std::ops::Range<usize> {
        self.rank * batch / self.world..(self.rank + 1) * batch / self.world
    }
}

/// Fills a batch with samples `first .. first + size` of `frames` (read with `reader`, centred by
/// `centre`, augmented), on the calling thread.
#[allow(clippy::too_many_arguments)]
pub fn make_batch(
    frames: &dyn LabelledFrames,
    reader: &mut dyn FrameReader,
    centre: &CentreSource,
    augment: &dyn Augment,
    spec: &BatchSpec,
    first: u64,
    size: usize,
    sample: &mut Sample,
    scratch: &mut SampleScratch,
) -> Result<BatchData, SourceError> {
    let camera = frames.camera();
    let layout = spec.layout.hand();
    let mut batch = BatchData::new(size, spec.crop.size, spec.crop.cube_mm, layout.len());
    for b in 0..size {
        let index = first + b as u64;
        // A synthetic frame is rendered only where its crop reads.
        let needed =
            |joints: &[[f64; 3]], size| centre.crop_pixels(index, &camera, size, layout, joints, spec.crop);
        let frame = reader.read_part(index, &needed)?;
        sample
            .fill_from_frame(index, frame.depth, &camera, layout, frame.joints, centre, spec.crop)
            .map_err(|error| SourceError::Sample { frame: frames.frame_name(index), error })?;
        augment.apply(sample, index);
        handtree_core::upright::turn(&mut sample.crop, spec.roll);
        write_sample(
            &mut batch,
            b,
            &sample.crop,
            layout,
            &sample.joints,
            &spec.dynamics,
            (&spec.template, &spec.viewpoint),
            scratch,
        );
    }
    Ok(batch)
}

/// Worker threads producing batches `start, start + 1, ...` in order (each the shard's part of
/// the batch).
pub struct Pipeline {
    receivers: Vec<Receiver<Result<BatchData, SourceError>>>,
    handles: Vec<JoinHandle<()>>,
    next: u64,
}

impl Pipeline {
    /// Starts `workers` threads (at least one) that fill `shard`'s part of batches from `start`
    /// on, each keeping at most `prefetch` batches ready.
    #[allow(clippy::too_many_arguments)]
    pub fn start(
        frames: Arc<dyn LabelledFrames>,
        centre: CentreSource,
        augment: Arc<dyn Augment>,
        spec: BatchSpec,
        start: u64,
        workers: usize,
        prefetch: usize,
        shard: Shard,
    ) -> Self {
        let part = shard.range(spec.batch);
        let workers = workers.max(1) as u64;
        let mut receivers = Vec::new();
        let mut handles = Vec::new();
        for w in 0..workers {
            let (tx, rx): (SyncSender<_>, _) = sync_channel(prefetch.max(1));
            let (frames, centre, augment, spec, part) =
                (frames.clone(), centre.clone(), augment.clone(), spec.clone(), part.clone());
            handles.push(std::thread::spawn(move || {
                let mut reader = frames.reader();
                let mut sample = Sample::blank(spec.crop);
                let mut scratch = SampleScratch::default();
                let mut k = start + w;
                loop {
                    let first = k * spec.batch as u64 + part.start as u64;
                    let batch = make_batch(
                        &*frames,
                        &mut *reader,
                        &centre,
                        &*augment,
                        &spec,
                        first,
                        part.len(),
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
    pub fn next_batch(&mut self) -> Result<BatchData, PipelineError> {
        let w = (self.next % self.receivers.len() as u64) as usize;
        self.next += 1;
        Ok(self.receivers[w].recv().map_err(|_| PipelineError::Stopped)??)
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
    use handtree_data::{SynthConfig, SynthFrames};

    fn spec() -> BatchSpec {
        let crop = CropSpec { cube_mm: 300.0, size: 32 };
        let template = PalmTemplate::mean_of(&[vec![
            [0.0, 0.0, 0.0],
            [24.0, 22.0, 8.0],
            [26.0, 82.0, 0.0],
            [-27.0, 70.0, 0.0],
        ]]);
        BatchSpec {
            batch: 3,
            crop,
            dynamics: DynamicsParams::default(),
            template,
            viewpoint: JointLayout::Canonical21.hand().palm.to_vec(),
            layout: JointLayout::Canonical21,
            roll: CropRoll::AsSeen,
        }
    }

    /// Batches are the same for any number of workers and any start.
    #[test]
    fn batches_do_not_depend_on_workers_or_start() {
        let frames: Arc<dyn LabelledFrames> = Arc::new(SynthFrames::train(SynthConfig::default(), 5, 0));
        let centre =
            CentreSource::Jittered { residuals: Arc::new(vec![[5.0, -3.0, 8.0], [0.0; 3]]), seed: 2 };
        let take = |workers: usize, start: u64, n: usize| {
            let mut p = Pipeline::start(
                frames.clone(),
                centre.clone(),
                Arc::new(NoAugment),
                spec(),
                start,
                workers,
                2,
                Shard::WHOLE,
            );
            (0..n).map(|_| p.next_batch().unwrap()).collect::<Vec<_>>()
        };
        let one = take(1, 0, 4);
        let three = take(3, 0, 4);
        assert_eq!(one, three);
        assert_eq!(take(2, 2, 2), one[2..].to_vec());
    }

    /// A reader that reads every frame whole (the default of [`FrameReader::read_part`]).
    struct Whole<'a>(Box<dyn FrameReader + 'a>);

    impl FrameReader for Whole<'_> {
        fn read(&mut self, index: u64) -> Result<handtree_data::LabelledFrame<'_>, SourceError> {
            self.0.read(index)
        }
    }

    /// Batches of realistic scenes rendered only where their crops read are the batches of the
    /// whole frames, bit for bit (no sensor noise, which is drawn per rendered pixel), with
    /// and without the non-rigid augmentation.
    #[test]
    fn scenes_rendered_in_part_give_the_batches_of_whole_frames() {
        let config = SynthConfig {
            sensor: handtree_data::synth::render::SensorEffects::NONE,
            ..SynthConfig::realistic()
        };
        let frames = SynthFrames::train(config, 9, 0);
        let centre =
            CentreSource::Jittered { residuals: Arc::new(vec![[12.0, -7.0, 9.0], [0.0; 3]]), seed: 3 };
        let augmented = Augmentation {
            config: AugmentConfig {
                mode: handtree_data::augment::AugmentMode::NonRigid,
                ..AugmentConfig::default()
            },
            layout: JointLayout::Canonical21,
        };
        for augment in [&NoAugment as &dyn Augment, &augmented] {
            let batch = |reader: &mut dyn FrameReader| {
                let (mut sample, mut scratch) = (Sample::blank(spec().crop), SampleScratch::default());
                make_batch(&frames, reader, &centre, augment, &spec(), 4, 6, &mut sample, &mut scratch)
                    .unwrap()
            };
            let part = batch(&mut *frames.reader());
            assert_eq!(part, batch(&mut Whole(frames.reader())));
        }
    }

    /// The shards of a batch are its parts, in order, for any batch size and world.
    #[test]
    fn shards_partition_every_batch() {
        for (batch, world) in [(8, 2), (7, 3), (3, 3), (32, 5)] {
            let parts: Vec<_> = (0..world).map(|rank| Shard { rank, world }.range(batch)).collect();
            assert_eq!(parts[0].start, 0);
            assert_eq!(parts[world - 1].end, batch);
            assert!(parts.windows(2).all(|w| w[0].end == w[1].start && !w[0].is_empty()));
        }
        let frames: Arc<dyn LabelledFrames> = Arc::new(SynthFrames::train(SynthConfig::default(), 5, 0));
        let centre = CentreSource::Jittered { residuals: Arc::new(vec![[5.0, -3.0, 8.0]]), seed: 2 };
        let batch = |shard: Shard| {
            let mut p =
                Pipeline::start(frames.clone(), centre.clone(), Arc::new(NoAugment), spec(), 1, 1, 1, shard);
            p.next_batch().unwrap()
        };
        let whole = batch(Shard::WHOLE);
        let (first, second) = (batch(Shard { rank: 0, world: 2 }), batch(Shard { rank: 1, world: 2 }));
        assert_eq!((first.size, second.size), (1, 2));
        assert_eq!(first.input, whole.input[..first.input.len()]);
        assert_eq!(second.input, whole.input[first.input.len()..]);
    }
}
