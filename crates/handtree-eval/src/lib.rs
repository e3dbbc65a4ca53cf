//! The field's evaluation of 3D hand pose: result files, errors in mm, success-rate curves,
//! figures and reports. Pure Rust; knows nothing of the network.
#![deny(missing_docs)]

pub mod evaluation;
pub mod metrics;
pub mod overlay;
pub mod plot;
pub mod real_frames;
pub mod report;
pub mod result_file;

pub use evaluation::{
    EvalError, Evaluation, JointSubset, MethodScore, Prediction, evaluate, evaluate_in, method_name_from_path,
};
pub use metrics::{JointErrors, default_thresholds, success_rate};
pub use real_frames::{RealFrames, RealFramesError, RealScore};
pub use report::ReportError;
pub use result_file::{PoseTable, ResultFileError};
