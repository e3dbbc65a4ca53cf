//! The labelled frames a run's configuration names: its training data and its held-out set,
//! as [`LabelledFrames`] trait objects (a new dataset is one more arm here and one reader in
//! handtree-data).

use std::sync::Arc;

use handtree_data::{LabelledFrames, NyuDir, NyuFrames, SynthFrames};

use crate::config::{DataConfig, RunConfig};
use crate::error::TrainError;

/// A run's training frames and held-out frames.
pub struct RunFrames {
    /// Training frames (endless or cycled).
    pub train: Arc<dyn LabelledFrames>,
    /// Held-out frames (validation during training, `eval --model`).
    pub held_out: Arc<dyn LabelledFrames>,
}

impl RunFrames {
    /// Opens the data `config` names. A synthetic run's held-out frames are the fixed test
    /// stream of its seed.
    pub fn open(config: &RunConfig) -> Result<Self, TrainError> {
        Ok(match &config.data {
            DataConfig::Synth { synth, repeat } => Self {
                train: Arc::new(SynthFrames::train(synth.clone(), config.train.seed, *repeat)),
                held_out: Arc::new(SynthFrames::test(synth.clone(), config.train.seed)),
            },
            DataConfig::NyuDir { train, val } => {
                let open = |p: &std::path::Path| {
                    NyuDir::open(p, 0).map(|dir| Arc::new(NyuFrames { dir }) as Arc<dyn LabelledFrames>)
                };
                Self {
                    train: open(train).map_err(handtree_data::SourceError::from)?,
                    held_out: open(val).map_err(handtree_data::SourceError::from)?,
                }
            }
        })
    }
}
