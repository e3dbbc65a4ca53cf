//! The labelled frames a run's configuration names: its training data and its held-out set,
//! as [`LabelledFrames`] trait objects in the run's joint layout (a new dataset is one more
//! layout in `handtree_data::dataset_root` and one reader in handtree-data).

use std::sync::Arc;

use handtree_data::{DatasetFrames, LabelledFrames, SourceError, SynthFrames, open_splits};

use crate::config::{DataConfig, RunConfig};
use crate::error::TrainError;

/// A run's training frames and held-out frames.
pub struct RunFrames {
    /// Training frames (endless or cycled).
    pub train: Arc<dyn LabelledFrames>,
    /// Held-out frames (validation during training, `eval --model`).
    pub held_out: Arc<dyn LabelledFrames>,
    /// The redundancy removal's (frames before, frames kept), where it ran.
    pub dedup: Option<(usize, usize)>,
}

impl RunFrames {
    /// Opens the data `config` names, labelled in the run's joint layout (synthetic hands are
    /// labelled in any layout, `union24` included). A synthetic run's held-out frames are the fixed test stream of its seed, drawn from its protocol's
    /// held-out distribution.
    pub fn open(config: &RunConfig) -> Result<Self, TrainError> {
        let layout = config.model.joints;
        Ok(match &config.data {
            DataConfig::Synth { synth, repeat, protocol } => {
                let (train, held_out) = protocol.distributions(synth);
                Self {
                    train: Arc::new(SynthFrames::train(train, config.train.seed, *repeat).labelled(layout)),
                    held_out: Arc::new(SynthFrames::test(held_out, config.train.seed).labelled(layout)),
                    dedup: None,
                }
            }
            DataConfig::Dataset { dataset, root, test_subject, dedup_mm, unreadable } => {
                let splits = open_splits(*dataset, root, *test_subject).map_err(SourceError::from)?;
                let mut train = DatasetFrames::new(splits.train.frames, &splits.train.name, layout)?
                    .on_unreadable(*unreadable);
                let dedup = (*dedup_mm > 0.0).then(|| train.remove_redundant(*dedup_mm));
                let held_out = DatasetFrames::new(splits.test.frames, &splits.test.name, layout)?;
                Self { train: Arc::new(train), held_out: Arc::new(held_out), dedup }
            }
        })
    }
}
