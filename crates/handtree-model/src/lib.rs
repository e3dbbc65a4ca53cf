//! The network of the paper, its constrained loss, training and inference, on tch (libtorch).
//! The only crate of the workspace that knows tensors; everything it hands out is plain data.
#![deny(missing_docs)]

pub mod batch;
pub mod benchmark;
pub mod centre_net;
pub mod centre_training;
pub mod config;
pub mod cuda;
pub mod data_parallel;
pub mod error;
pub mod export;
pub mod held_out;
pub mod inference;
pub mod localiser;
pub mod loss;
pub mod model;
pub mod model_config;
pub mod network;
pub mod onnx;
pub mod onnx_engine;
pub mod optimizer;
pub mod pipeline;
pub mod precision;
pub mod run_dir;
pub mod sources;
pub mod train;
pub mod tree_layout;

pub use config::{
    Architecture, DataConfig, LossConfig, ModelConfig, Preset, RunConfig, TrainConfig, Variant,
};
pub use cuda::{cuda_available, load_cuda_backend};
pub use error::TrainError;
pub use precision::{ConvLayout, Precision};
pub use tch::Device;

/// Sets libtorch's intra-op threads, which are also those of the ONNX Runtime sessions a model
/// loaded afterwards runs on ([`model::Model::use_engine`]).
pub fn set_threads(n: usize) {
    tch::set_num_threads(n.max(1) as i32);
}
