//! The mean of the weights of kept checkpoints, written as a run's final weights: stochastic
//! weight averaging after the fact, for a run that kept copies of its checkpoints but did not
//! average (`train.average_from` does it during training, to the same bits):
//!
//!   cargo run --release -p handtree-model --example average_checkpoints -- OUT.safetensors CK1 CK2 ...
//!
//! The checkpoints are added in the order given (a run adds them in step order). OUT is written
//! atomically, in `model.safetensors`' names; put it in a run folder as `model.safetensors`.

use std::path::{Path, PathBuf};

use handtree_model::run_dir::write_tensors_atomic;
use handtree_model::weight_average::WeightAverage;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    let [out, checkpoints @ ..] = args.as_slice() else {
        return Err("usage: average_checkpoints OUT.safetensors CHECKPOINT...".into());
    };
    let paths: Vec<&Path> = checkpoints.iter().map(PathBuf::as_path).collect();
    let average = WeightAverage::of_checkpoints(&paths)?;
    write_tensors_atomic(out, &average.mean)?;
    println!("{}: the mean of {} checkpoints' weights", out.display(), average.count);
    Ok(())
}
