//! Inference: a trained run predicts the 21 canonical joints (camera mm) of hand crops.

use std::path::Path;

use handtree_core::{Crop, CropSpec, JOINT_COUNT};
use tch::{Device, Kind, Tensor};

use crate::train::{Model, RunDir, TrainError};

/// A trained model ready to predict.
pub struct Predictor {
    model: Model,
}

impl Predictor {
    /// Loads the run in `dir` (final weights, or the last checkpoint of an unfinished run).
    pub fn load(dir: &Path, device: Device) -> Result<Self, TrainError> {
        Ok(Self { model: Model::load(&RunDir::new(dir), device)? })
    }

    /// Wraps a model.
    pub fn from_model(model: Model) -> Self {
        Self { model }
    }

    /// The crop the network expects.
    pub fn crop_spec(&self) -> CropSpec {
        self.model.config.model.crop_spec()
    }

    /// The run's configuration.
    pub fn config(&self) -> &crate::config::RunConfig {
        &self.model.config
    }

    /// Predicts the joints (camera mm, canonical order) of each crop, in one batch.
    pub fn predict(&self, crops: &[&Crop]) -> Vec<[[f64; 3]; JOINT_COUNT]> {
        if crops.is_empty() {
            return Vec::new();
        }
        let spec = self.crop_spec();
        let s = spec.size;
        let half = (spec.cube_mm / 2.0) as f32;
        let mut input = Vec::with_capacity(crops.len() * s * s);
        for c in crops {
            assert_eq!(c.size(), s, "crop size must be the model's");
            input.extend(c.depth().iter().map(|d| d / half));
        }
        let device = self.model.vs.device();
        let x =
            Tensor::from_slice(&input).view([crops.len() as i64, 1, s as i64, s as i64]).to_device(device);
        let pose = self.model.predict(&x).to_device(Device::Cpu).to_kind(Kind::Double);
        let flat: Vec<f64> = Vec::try_from(pose.flatten(0, -1)).expect("f64 poses");
        crops
            .iter()
            .zip(flat.chunks_exact(3 * JOINT_COUNT))
            .map(|(c, p)| {
                let m = c.transform().centre();
                std::array::from_fn(|j| [p[3 * j] + m[0], p[3 * j + 1] + m[1], p[3 * j + 2] + m[2]])
            })
            .collect()
    }
}
