//! `handtree`: the command line. Each verb lives in `commands/`; errors print their whole
//! chain and exit with code 2.

mod commands;
mod shared_data;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// 3D hand pose recovery from one depth image (Madadi et al., global-to-local tree CNN).
#[derive(Parser)]
#[command(name = "handtree", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Score result files (the field's uvd format) against a ground truth.
    Eval(commands::eval::EvalArgs),
    /// Crop one depth frame around the hand and draw its labelled joints.
    Crop(commands::crop::CropArgs),
    /// Render synthetic hands to disk (NYU format) with a contact sheet.
    Synth(commands::synth::SynthArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Eval(args) => commands::eval::run(args),
        Command::Crop(args) => commands::crop::run(args),
        Command::Synth(args) => commands::synth::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
