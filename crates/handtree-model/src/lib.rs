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

/// Keeps the memory libtorch frees for its next allocation instead of handing it back to the
/// kernel. glibc serves a block above its mmap threshold (adaptive, from 128 KiB) with a fresh
/// mapping and unmaps it on free, so every training step faulted its activations back in and
/// the kernel zeroed their pages: in `perf`, 14 % of a cpu-preset step's samples were in the
/// kernel (page faults, page clearing, unmapping). Blocks up to glibc's largest threshold
/// (32 MiB) now come from the heap, which is trimmed only when 1 GiB lies free at its top; the
/// step is 1.2x as fast on an AVX2-only EPYC (docs/training.md). Call once, first thing in
/// `main`. Elsewhere than glibc it does nothing.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets the allocator's parameters; any value is valid for these two.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}

/// Sets libtorch's intra-op threads, which are also those of the ONNX Runtime sessions a model
/// loaded afterwards runs on ([`model::Model::use_engine`]).
pub fn set_threads(n: usize) {
    tch::set_num_threads(n.max(1) as i32);
}
