//! The ML-free core of handtree: cameras, datasets' joint layouts, and file helpers.
//!
//! Every step of the data path (see `design.md`) is a module with plain types in and out.
#![deny(missing_docs)]

pub mod atomic_file;
pub mod camera;
pub mod dataset;

pub use atomic_file::{write_atomic, write_atomic_with};
pub use camera::CameraIntrinsics;
pub use dataset::{Dataset, EvalJoint, UnknownDataset};
