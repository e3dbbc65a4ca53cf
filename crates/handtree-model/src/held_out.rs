//! Held-out sets on the user's path: each frame is centred by a [`Localiser`] (the run's
//! test-time centres, a centres file, or the ground-truth diagnostic), cropped where every
//! sample is made (`handtree_data::Sample`), and kept with its crop transform and its labels in
//! camera mm, so that scores and pictures need no second projection.

use handtree_core::{Crop, CropTransform, DepthImage, PalmTemplate};
use handtree_data::{CentreErrorStats, CentreStrategy, LabelledFrames, Sample, SourceError};

use crate::batch::{BatchData, SampleScratch, write_sample};
use crate::config::RunConfig;
use crate::error::TrainError;
use crate::localiser::Localiser;
use crate::model::{Model, Scores};
use crate::pipeline::BatchSpec;
use crate::sources::RunFrames;

/// Frames localised and read per chunk (the chunk's depth images are held at once).
const CHUNK: usize = 64;
/// Crops kept whole for pictures.
const PICTURES: usize = 24;

/// A held-out set in memory, in batches, with everything its scores and pictures need.
pub struct HeldOut {
    /// The network inputs and loss targets, in batches of up to 64.
    pub batches: Vec<BatchData>,
    /// Per frame, the crop transform (camera mm <-> crop pixels).
    pub transforms: Vec<CropTransform>,
    /// Per frame, the labels in the run's joint layout (camera mm).
    pub truth: Vec<Vec<[f64; 3]>>,
    /// Per frame, the centre used minus the labels' palm centre (mm).
    pub centre_offsets: Vec<[f64; 3]>,
    /// The first frames' crops, for pictures.
    pub pictures: Vec<Crop>,
    /// How the centres were found.
    pub strategy: CentreStrategy,
}

impl HeldOut {
    /// The first `n` frames of `frames` (all of a smaller finite set), centred by `localiser`.
    pub fn build(
        frames: &dyn LabelledFrames,
        n: usize,
        localiser: &Localiser<'_>,
        spec: &BatchSpec,
    ) -> Result<Self, TrainError> {
        let n = frames.len().map_or(n, |len| n.min(len));
        let camera = frames.camera();
        let layout = spec.layout.hand();
        let mut reader = frames.reader();
        let mut set = HeldOut {
            batches: Vec::new(),
            transforms: Vec::with_capacity(n),
            truth: Vec::with_capacity(n),
            centre_offsets: Vec::with_capacity(n),
            pictures: Vec::new(),
            strategy: localiser.strategy(),
        };
        let mut sample = Sample::blank(spec.crop);
        let mut scratch = SampleScratch::default();
        let mut depths: Vec<DepthImage> = Vec::new();
        let mut joints: Vec<Vec<[f64; 3]>> = Vec::new();
        for first in (0..n).step_by(CHUNK) {
            let size = CHUNK.min(n - first);
            depths.truncate(0);
            joints.truncate(0);
            for i in first..first + size {
                // As in training, a synthetic frame whose centre is known before its depth is
                // rendered only where its crop reads.
                let needed =
                    |j: &[[f64; 3]], frame| localiser.crop_pixels(i as u64, &camera, frame, j, spec.crop);
                let f = reader.read_part(i as u64, &needed)?;
                depths.push(f.depth.clone());
                joints.push(f.joints.to_vec());
            }
            let pairs: Vec<(&DepthImage, &[[f64; 3]])> =
                depths.iter().zip(&joints).map(|(d, j)| (d, j.as_slice())).collect();
            let centres = localiser.centres(first as u64, &pairs, &camera).map_err(|(k, error)| {
                SourceError::Sample { frame: frames.frame_name((first + k) as u64), error }
            })?;
            let mut batch = BatchData::new(size, spec.crop.size, spec.crop.cube_mm, layout.len());
            for (b, ((depth, j), c)) in depths.iter().zip(&joints).zip(&centres).enumerate() {
                sample.fill_at(depth, &camera, j, *c, spec.crop).map_err(|error| SourceError::Sample {
                    frame: frames.frame_name((first + b) as u64),
                    error,
                })?;
                handtree_core::upright::turn(&mut sample.crop, spec.roll);
                write_sample(
                    &mut batch,
                    b,
                    &sample.crop,
                    layout,
                    j,
                    &spec.dynamics,
                    (&spec.template, &spec.viewpoint),
                    &mut scratch,
                );
                let p = layout.palm_centre(j);
                set.centre_offsets.push([c[0] - p[0], c[1] - p[1], c[2] - p[2]]);
                set.transforms.push(*sample.crop.transform());
                set.truth.push(j.clone());
                if set.pictures.len() < PICTURES {
                    set.pictures.push(sample.crop.clone());
                }
            }
            set.batches.push(batch);
        }
        Ok(set)
    }

    /// Frames.
    pub fn len(&self) -> usize {
        self.truth.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.truth.is_empty()
    }

    /// How far the centres lie from the labels' palm centres.
    pub fn centre_error(&self) -> Option<CentreErrorStats> {
        CentreErrorStats::of(&self.centre_offsets)
    }
}

/// What the workers need to make a run's batches.
pub fn batch_spec(config: &RunConfig, template: PalmTemplate) -> BatchSpec {
    BatchSpec {
        batch: config.train.batch,
        crop: config.model.crop_spec(),
        dynamics: config.loss.dynamics_params,
        template,
        viewpoint: config.model.viewpoint_joints(),
        layout: config.model.joints,
        roll: config.model.roll,
    }
}

/// The first `n` held-out frames of a run, centred by `localiser` (`model.localiser()`: the
/// run's own test-time centres, what the training log and `eval --model` score).
pub fn held_out(model: &Model, n: usize, localiser: &Localiser<'_>) -> Result<HeldOut, TrainError> {
    let frames = RunFrames::open(&model.config)?;
    HeldOut::build(&*frames.held_out, n, localiser, &batch_spec(&model.config, model.template.clone()))
}

/// The first `n` training frames, centred on their labels, unaugmented (how well a run fits
/// what it trained on; a diagnostic).
pub fn training_samples(model: &Model, n: usize) -> Result<HeldOut, TrainError> {
    let frames = RunFrames::open(&model.config)?;
    let spec = batch_spec(&model.config, model.template.clone());
    HeldOut::build(&*frames.train, n, &Localiser::ground_truth(model.config.model.joints), &spec)
}

/// `model`'s scores on `set` (the first frames of the run's held-out stream, `held_out`) as the
/// user's path makes them: [`Model::score`]'s one crop a frame, then, on the depth path of a
/// run that re-centres (`model.recentre`), its further crops ([`crate::inference::recentre`]),
/// the frames read again. What `eval --model` and the run's report score; the training log's
/// curve is the one crop.
pub fn score_as_predicted(model: &Model, set: &HeldOut) -> Result<Scores, TrainError> {
    let scores = model.score(set);
    if model.config.model.recentre == 0 || set.strategy != CentreStrategy::Depth {
        return Ok(scores);
    }
    let Scores { mut predicted, loss, .. } = scores;
    let frames = RunFrames::open(&model.config)?;
    let (frames, camera) = (&*frames.held_out, frames.held_out.camera());
    let mut reader = frames.reader();
    for first in (0..set.len()).step_by(CHUNK) {
        let end = (first + CHUNK).min(set.len());
        let depths: Vec<DepthImage> =
            (first..end).map(|i| reader.read(i as u64).map(|f| f.depth.clone())).collect::<Result<_, _>>()?;
        let refs: Vec<&DepthImage> = depths.iter().collect();
        crate::inference::recentre(model, &refs, &camera, &mut predicted[first..end]);
    }
    Ok(Scores::of(model.joint_count(), &set.truth, predicted, loss))
}
