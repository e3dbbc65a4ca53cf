//! `handtree export`: a trained run's pose network as ONNX or as safetensors for PyTorch
//! (`scripts/handtree_model.py`).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use clap::builder::{PossibleValuesParser, TypedValueParser};
use handtree_model::Device;
use handtree_model::export::{ExportFormat, export};
use handtree_model::model::Model;
use handtree_model::run_dir::RunDir;

/// Arguments of `handtree export`.
#[derive(Args, Debug)]
pub struct ExportArgs {
    /// The run folder (its final weights, or the last checkpoint).
    #[arg(long)]
    model: PathBuf,
    /// `onnx` (IR 8, opset 17: what ONNX Runtime runs here) or `safetensors` (weights with the
    /// network's structure as metadata, for scripts/handtree_model.py).
    #[arg(long, value_parser = format_arg())]
    format: ExportFormat,
    /// The file to write.
    #[arg(long)]
    out: PathBuf,
}

fn format_arg() -> impl TypedValueParser<Value = ExportFormat> {
    PossibleValuesParser::new(ExportFormat::ALL.map(ExportFormat::name))
        .map(|s| s.parse().expect("a listed name"))
}

/// Runs `handtree export`.
pub fn run(args: ExportArgs) -> Result<()> {
    let model = Model::load(&RunDir::new(&args.model), Device::Cpu)
        .with_context(|| format!("{}: cannot load the run", args.model.display()))?;
    let bytes = export(&model, args.format, &args.out)?;
    println!(
        "wrote {} ({} format, {:.1} MB): input [B, 1, {s}, {s}], outputs in half-cube units ({} mm)",
        args.out.display(),
        args.format.name(),
        bytes as f64 / 1e6,
        model.config.model.cube_mm / 2.0,
        s = model.config.model.input_size,
    );
    Ok(())
}
