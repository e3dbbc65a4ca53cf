//! The model crate's error: what stops training, loading or scoring a run.

use std::path::Path;

use handtree_data::SourceError;

use crate::pipeline::PipelineError;

/// Why training, loading or scoring stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A loss term became NaN or infinite.
    #[error(
        "step {step}: loss term {term} is {value} (not finite); training stopped (its last checkpoint, if it wrote one, is kept to resume from)"
    )]
    NotFinite {
        /// The step.
        step: usize,
        /// The term's name.
        term: &'static str,
        /// Its value.
        value: f64,
    },
    /// The run directory or its files are unusable (the message names the file).
    #[error("{0}")]
    Run(String),
    /// A training or held-out frame could not be read or turned into a sample.
    #[error(transparent)]
    Source(#[from] SourceError),
    /// The data pipeline stopped.
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
    /// Data-parallel training failed (a rank stopped, the rendezvous failed, a port is in use).
    #[error(transparent)]
    Parallel(#[from] handtree_c10d::DistError),
    /// libtorch failed.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
}

/// A run-folder error naming `path`.
pub fn run_err(path: &Path, what: impl std::fmt::Display) -> TrainError {
    TrainError::Run(format!("{}: {what}", path.display()))
}
