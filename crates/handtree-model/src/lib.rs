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
pub mod first_block;
pub mod held_out;
pub mod inference;
pub mod localiser;
pub mod loss;
pub mod model;
pub mod model_config;
pub mod network;
pub mod onnx;
pub mod onnx_engine;
mod openmp;
pub mod optimizer;
pub mod pipeline;
pub mod precision;
pub mod run_dir;
pub mod sources;
pub mod train;
pub mod tree_layout;
pub mod weight_average;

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

/// The spin count of libgomp's idle threads (`GOMP_SPINCOUNT`) for the commands that train.
/// At libgomp's default (300,000 spins) libtorch's OpenMP threads keep spinning between a
/// step's parallel regions on the cores the data workers need: on 2 AVX2 cores, 21 % of a
/// pipeline-fed training run's samples were that spin. At 1,000, fed training ran at 201
/// against 180 images/s (medians of 4 alternated pairs) and the step alone at 106.6 against
/// 105.6 ms, unchanged (docs/training.md); at 0 (`OMP_WAIT_POLICY=PASSIVE`) the step alone was
/// up to 1.3x slower.
pub const TRAINING_GOMP_SPINCOUNT: &str = "1000";

/// Replaces this process with itself (the same program, arguments and environment) plus
/// `GOMP_SPINCOUNT` at [`TRAINING_GOMP_SPINCOUNT`], where the environment sets neither it nor
/// `OMP_WAIT_POLICY` (a user's setting stands): libgomp reads them once, when it is loaded with
/// libtorch, before `main` runs. Returns `Ok` where there is nothing to do, and the error where
/// the restart failed (the process then goes on as it is). Call it first in `main`, before any
/// thread starts, for a command that trains.
pub fn restart_with_training_openmp_spin() -> std::io::Result<()> {
    if std::env::var_os("GOMP_SPINCOUNT").is_some() || std::env::var_os("OMP_WAIT_POLICY").is_some() {
        return Ok(());
    }
    use std::os::unix::process::CommandExt;
    let mut args = std::env::args_os();
    let mut command = std::process::Command::new(std::env::current_exe()?);
    if let Some(arg0) = args.next() {
        command.arg0(arg0);
    }
    Err(command.args(args).env("GOMP_SPINCOUNT", TRAINING_GOMP_SPINCOUNT).exec())
}

/// Sets libtorch's intra-op threads, which are also those of the ONNX Runtime sessions a model
/// loaded afterwards runs on ([`model::Model::use_engine`]).
pub fn set_threads(n: usize) {
    tch::set_num_threads(n.max(1) as i32);
}
