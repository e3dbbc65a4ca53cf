//! The network of the paper, its constrained loss, training and inference, on tch (libtorch).
//! The only crate of the workspace that knows tensors; everything it hands out is plain data.
#![deny(missing_docs)]

pub mod batch;
pub mod benchmark;
pub mod config;
pub mod cuda;
pub mod inference;
pub mod loss;
pub mod network;
pub mod optimizer;
pub mod pipeline;
pub mod train;

pub use config::{Architecture, DataConfig, LossConfig, ModelConfig, RunConfig, TrainConfig};
pub use cuda::{cuda_available, load_cuda_backend};
pub use tch::Device;
