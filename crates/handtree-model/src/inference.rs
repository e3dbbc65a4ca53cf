//! Inference on depth frames, as a user runs it: each frame's hand centre from the run's
//! [`Localiser`] (depth-only and refined, or a centres file), the cube crop made where every
//! sample is made (`handtree_data::Sample`), the pose network, joints in camera mm.

use std::path::Path;

use handtree_core::{CameraIntrinsics, Crop, CropSpec, DepthImage};
use handtree_data::{Sample, SampleError};
use tch::Device;

use crate::error::TrainError;
use crate::localiser::Localiser;
use crate::model::{Engine, Model};
use crate::run_dir::RunDir;

/// One frame's prediction: its crop (with the transform back to camera mm) and its joints.
#[derive(Debug, Clone)]
pub struct Prediction {
    /// The crop the network read.
    pub crop: Crop,
    /// The joints in the run's layout (camera mm).
    pub joints: Vec<[f64; 3]>,
}

/// A trained model ready to predict.
pub struct Predictor {
    model: Model,
}

impl Predictor {
    /// Loads the run in `dir` (final weights, or the last checkpoint of an unfinished run),
    /// its pose network on `engine`.
    pub fn load(dir: &Path, device: Device, engine: Engine) -> Result<Self, TrainError> {
        let run = RunDir::new(dir);
        let mut model = Model::load(&run, device)?;
        model.use_engine(engine, &run)?;
        Ok(Self { model })
    }

    /// Wraps a model.
    pub fn from_model(model: Model) -> Self {
        Self { model }
    }

    /// The model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// The crop the network expects.
    pub fn crop_spec(&self) -> CropSpec {
        self.model.config.model.crop_spec()
    }

    /// Predicts frames `first ..` (`depths`, seen by `camera`) with centres from `localiser`.
    /// On failure, the position of the first frame without a centre and why; nothing is
    /// predicted then.
    pub fn predict_frames(
        &self,
        first: u64,
        depths: &[&DepthImage],
        camera: &CameraIntrinsics,
        localiser: &Localiser<'_>,
    ) -> Result<Vec<Prediction>, (usize, SampleError)> {
        let unlabelled: &[[f64; 3]] = &[];
        let pairs: Vec<(&DepthImage, &[[f64; 3]])> = depths.iter().map(|d| (*d, unlabelled)).collect();
        let centres = localiser.centres(first, &pairs, camera)?;
        let mut crops = Vec::with_capacity(depths.len());
        for (k, (depth, c)) in depths.iter().zip(&centres).enumerate() {
            crops.push(self.crop_at(depth, camera, *c).map_err(|e| (k, e))?);
        }
        let refs: Vec<&Crop> = crops.iter().collect();
        let joints = self.model.predict_crops(&refs);
        Ok(crops.into_iter().zip(joints).map(|(crop, joints)| Prediction { crop, joints }).collect())
    }

    /// The cube crop of `depth` at `centre` (camera mm), made where every sample is made.
    fn crop_at(
        &self,
        depth: &DepthImage,
        camera: &CameraIntrinsics,
        centre: [f64; 3],
    ) -> Result<Crop, SampleError> {
        let spec = self.crop_spec();
        let mut s = Sample::blank(spec);
        s.fill_at(depth, camera, &[], centre, spec)?;
        Ok(s.crop)
    }

    /// A live frame's centre: the coarse depth-only centre (camera mm, from the nearest blob or
    /// a tracker) refined by the run's centre network, as on `predict`'s depth path; unchanged
    /// where the run has none.
    pub fn refine_centre(&self, depth: &DepthImage, camera: &CameraIntrinsics, coarse: [f64; 3]) -> [f64; 3] {
        match &self.model.centre {
            Some(net) => net.refine(&[(depth, coarse)], camera)[0],
            None => coarse,
        }
    }

    /// Runs both networks once on an empty `width` x `height` frame, so that the first real
    /// frame does not pay for the engines' first-run set-up (a live source would drop frames
    /// meanwhile).
    pub fn warm_up(&self, camera: &CameraIntrinsics, width: usize, height: usize) {
        let depth = DepthImage::zeros(width, height);
        let centre = self.refine_centre(&depth, camera, [0.0, 0.0, 600.0]);
        let centre = if centre.iter().all(|c| c.is_finite()) && centre[2] > 100.0 {
            centre
        } else {
            [0.0, 0.0, 600.0]
        };
        let _ = self.predict_at(&depth, camera, centre);
    }

    /// Predicts one frame at a given centre (camera mm): the live path, one frame at a time.
    pub fn predict_at(
        &self,
        depth: &DepthImage,
        camera: &CameraIntrinsics,
        centre: [f64; 3],
    ) -> Result<Prediction, SampleError> {
        let crop = self.crop_at(depth, camera, centre)?;
        let joints = self.model.predict_crops(&[&crop]).remove(0);
        Ok(Prediction { crop, joints })
    }
}
