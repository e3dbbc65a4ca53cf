//! One module per CLI verb.

pub mod ablation;
pub mod augment;
pub mod bench;
pub mod camera;
pub mod centres;
pub mod crop;
pub mod crossval;
pub mod dedup;
pub mod demo;
pub mod device;
pub mod eval;
pub mod export;
pub mod hand_arg;
pub mod launch;
pub mod live;
pub mod model_arg;
pub mod predict;
pub mod real;
pub mod run_report;
pub mod synth;
pub mod test;
pub mod train;
