//! `handtree`: the command line. Each verb lives in `commands/`; errors print their whole
//! chain and exit with code 2.

mod commands;
mod project_data;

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
    /// Render synthetic hands to disk (NYU's format, or a dataset's own layout) with a contact sheet.
    Synth(commands::synth::SynthArgs),
    /// Train the network (a preset and variant, or a TOML configuration) into a run folder.
    Train(commands::train::TrainArgs),
    /// Predict joints of depth frames with a trained run.
    Predict(commands::predict::PredictArgs),
    /// Write a trained network as ONNX, or as safetensors for PyTorch (scripts/handtree_model.py).
    Export(commands::export::ExportArgs),
    /// Run a trained run on a dataset's test split and write the field's result file.
    Test(commands::test::TestArgs),
    /// MSRA's leave-one-subject-out protocol: a run per fold, the mean over all frames.
    Crossval(commands::crossval::CrossvalArgs),
    /// The main job: synthetic data, a few minutes of training, evaluation and the report.
    Demo(commands::demo::DemoArgs),
    /// The paper's redundancy removal over a label file.
    Dedup(commands::dedup::DedupArgs),
    /// A grid of crops and their (non-rigid) augmentations.
    Augment(commands::augment::AugmentArgs),
    /// Speed of training and inference, and the same network in PyTorch.
    Bench(commands::bench::BenchArgs),
    /// The paper's ablation study on synthetic data: every method, the same budget, one table.
    Ablation(commands::ablation::AblationArgs),
    /// Live: a depth source through the network to a page in the browser, at camera rate.
    Live(commands::live::LiveArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // A closed stdout (`handtree eval ... | head`) ends the process quietly, as it does for the
    // shell's own tools, instead of panicking in `println!`. Not for `train`: a data-parallel
    // rank writes to its peers' sockets through Gloo, and a peer that died must be an error
    // naming it, not a SIGPIPE that ends this rank unheard (seen under load, 2026-12-24).
    if !matches!(cli.command, Command::Train(_)) {
        // SAFETY: restoring the default action of SIGPIPE before any thread is started.
        unsafe {
            libc::signal(libc::SIGPIPE, libc::SIG_DFL);
        }
    }
    handtree_model::keep_freed_memory();
    // The commands that train restart with libgomp's idle threads spinning briefly, so that
    // they leave the cores to the data workers.
    if matches!(
        cli.command,
        Command::Train(_) | Command::Demo(_) | Command::Ablation(_) | Command::Crossval(_)
    ) && let Err(e) = handtree_model::restart_with_training_openmp_spin()
    {
        eprintln!(
            "note: training goes on with libgomp's own spin count: restarting with GOMP_SPINCOUNT={} failed ({e})",
            handtree_model::TRAINING_GOMP_SPINCOUNT
        );
    }
    let result = match cli.command {
        Command::Eval(args) => commands::eval::run(args),
        Command::Crop(args) => commands::crop::run(args),
        Command::Synth(args) => commands::synth::run(args),
        Command::Train(args) => commands::train::run(args),
        Command::Predict(args) => commands::predict::run(args),
        Command::Export(args) => commands::export::run(args),
        Command::Test(args) => commands::test::run(args),
        Command::Crossval(args) => commands::crossval::run(args),
        Command::Demo(args) => commands::demo::run(args),
        Command::Dedup(args) => commands::dedup::run(args),
        Command::Augment(args) => commands::augment::run(args),
        Command::Bench(args) => commands::bench::run(args),
        Command::Ablation(args) => commands::ablation::run(args),
        Command::Live(args) => commands::live::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
