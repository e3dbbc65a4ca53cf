//! Stochastic weight averaging (`train.average_from`; Izmailov et al., *Averaging Weights Leads
//! to Wider Optima and Better Generalization*, 2018): the running mean of the pose network's
//! weights at the checkpoints of a run's last steps, which becomes the run's final weights.
//! SGD at a small constant rate wanders around a minimum; the mean of where it has been lies
//! nearer the middle than any one step. The network has no batch statistics (no batch norm), so
//! the mean needs nothing recomputed. Kept on rank 0 only (every rank holds the same weights),
//! in fp32 whatever the training precision, and carried by the checkpoint (`avg.` names), so a
//! resumed run averages exactly as one that was never stopped.

use std::path::Path;

use tch::{Kind, Tensor};

use crate::error::{TrainError, run_err};
use crate::run_dir::Checkpoint;

/// The mean of the weights added so far, by parameter name (sorted, as
/// [`crate::model::Model::named_params`]).
pub struct WeightAverage {
    /// Checkpoints averaged.
    pub count: usize,
    /// The mean, in fp32.
    pub mean: Vec<(String, Tensor)>,
}

impl WeightAverage {
    /// An average of nothing yet, shaped as `params`.
    pub fn new(params: &[(String, Tensor)]) -> Self {
        let mean = params.iter().map(|(n, p)| (n.clone(), p.zeros_like().to_kind(Kind::Float))).collect();
        Self { count: 0, mean }
    }

    /// The mean of the weights of the checkpoints at `paths`, added in that order: what a run
    /// with `train.average_from` computes from the same checkpoints, to the bit (the test
    /// `tests/weight_average.rs` holds it to that). For checkpoints kept from a run that did
    /// not average (`examples/average_checkpoints.rs`). Every checkpoint must hold the same
    /// parameters, by name and shape.
    pub fn of_checkpoints(paths: &[&Path]) -> Result<Self, TrainError> {
        let mut average: Option<Self> = None;
        for path in paths {
            let weights = Checkpoint::weights(path)?;
            let avg = average.get_or_insert_with(|| Self::new(&weights));
            let same = weights.len() == avg.mean.len()
                && weights.iter().zip(&avg.mean).all(|((a, x), (b, y))| a == b && x.size() == y.size());
            if !same {
                return Err(run_err(path, format!("holds other parameters than {}", paths[0].display())));
            }
            avg.add(&weights);
        }
        average.ok_or_else(|| TrainError::Run("no checkpoints to average".into()))
    }

    /// The same tensors, shared (to write them without a copy).
    pub fn shallow_clone(&self) -> Self {
        Self {
            count: self.count,
            mean: self.mean.iter().map(|(n, t)| (n.clone(), t.shallow_clone())).collect(),
        }
    }

    /// Adds one set of weights (the same names, in the same order): mean += (w - mean) / n,
    /// in place. The first set is taken as it is (to the bit, in fp32).
    pub fn add(&mut self, params: &[(String, Tensor)]) {
        self.count += 1;
        let n = self.count as f64;
        tch::no_grad(|| {
            for ((name, m), (other, p)) in self.mean.iter_mut().zip(params) {
                debug_assert_eq!(name, other, "averaged weights come in the parameters' order");
                let step = (p.to_kind(Kind::Float) - &*m) / n;
                let _ = m.g_add_(&step);
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_running_mean_is_the_mean_and_starts_at_the_first_set_exactly() {
        let set = |v: &[f32]| vec![("w".to_string(), Tensor::from_slice(v))];
        let mut avg = WeightAverage::new(&set(&[9.0, 9.0]));
        avg.add(&set(&[0.1, -3.0]));
        assert_eq!(Vec::<f32>::try_from(&avg.mean[0].1).unwrap(), vec![0.1, -3.0]);
        avg.add(&set(&[0.3, 1.0]));
        avg.add(&set(&[0.5, 5.0]));
        let got = Vec::<f32>::try_from(&avg.mean[0].1).unwrap();
        assert_eq!(avg.count, 3);
        assert!((got[0] - 0.3).abs() < 1e-6 && (got[1] - 1.0).abs() < 1e-6, "{got:?}");
    }
}
