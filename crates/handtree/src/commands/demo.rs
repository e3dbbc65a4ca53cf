//! `handtree demo`: the main job on the embedded default data: render synthetic hands, train
//! the `cpu` preset for a few minutes, score it on the held-out synthetic set, write the report.

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::Args;
use handtree_data::SynthConfig;
use handtree_model::config::Preset;
use handtree_model::train::train;
use handtree_model::{Precision, RunConfig};

use crate::commands::centres::CentreArgs;
use crate::commands::device::DeviceArg;
use crate::commands::run_report::write_run_report;
use crate::commands::synth::write_contact_sheet;
use crate::commands::train::{Progress, precision_arg};

/// Arguments of `handtree demo`.
#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Minutes of training (the step count is set for ~200 images/s, with the lr drop at 3/4).
    #[arg(long, default_value_t = 5.0)]
    minutes: f64,
    /// The run folder (replaced if it holds an earlier demo).
    #[arg(long, default_value = "runs/demo")]
    out: PathBuf,
    /// Held-out samples scored in the report.
    #[arg(long, default_value_t = 1000)]
    frames: usize,
    /// Training arithmetic (`auto`: bf16 where this CPU has AVX512-BF16 or AMX).
    #[arg(long, default_value = "auto", value_parser = precision_arg())]
    precision: Precision,
    /// Device.
    #[command(flatten)]
    device: DeviceArg,
}

/// Runs `handtree demo`.
pub fn run(args: DemoArgs) -> Result<()> {
    let device = args.device.device()?;
    if !args.minutes.is_finite() || args.minutes <= 0.0 || args.frames == 0 {
        bail!("--minutes must be positive and --frames at least 1");
    }
    let mut config = RunConfig::preset(Preset::Cpu);
    // A first plan at ~200 images/s; after its first steps the run measures its speed on this
    // machine and fixes the steps (and the lr drop at 3/4) to fill the budget.
    let steps = ((args.minutes * 60.0 * 200.0 / config.train.batch as f64) as usize).max(10);
    config.train.steps = steps;
    config.train.lr_steps = vec![steps * 3 / 4];
    config.train.minutes = args.minutes;
    config.train.plan_from_minutes = true;
    config.train.precision = args.precision;
    // The centre network's stage scales with the budget: ~15 % of a 5-minute demo here.
    let share = (args.minutes / 5.0).min(1.0);
    let k = &mut config.centre;
    let scaled = |full: usize, least: usize| ((full as f64 * share) as usize).max(least);
    (k.steps, k.train_frames, k.calibration_frames) =
        (scaled(k.steps, 20), scaled(k.train_frames, 64), scaled(k.calibration_frames, 32));
    // And is held to 30 % of the minutes (86 s of 300 on the AMX host, 139 s on 2 AVX2 cores
    // before): on a slower host its passes train the steps that fit.
    k.max_seconds = 0.3 * args.minutes * 60.0;
    config.name = "cpu/demo".into();
    if args.out.join("checkpoint.safetensors").exists() {
        std::fs::remove_dir_all(&args.out)?;
    }
    std::fs::create_dir_all(&args.out)?;
    let synth = SynthConfig::default();
    write_contact_sheet(&synth, config.train.seed, 36, &args.out.join("synthetic_hands.png"))?;
    println!(
        "1/3 synthetic hands: {} (training draws a fresh stream of them)",
        args.out.join("synthetic_hands.png").display()
    );
    println!(
        "2/3 training for ~{:.0} min: the centre network, then the cpu preset (steps planned from the measured speed, batch {})",
        args.minutes, config.train.batch
    );
    let mut progress = Progress::new();
    let summary = train(&args.out, &config, false, device, &mut progress)?;
    println!("    {} steps at {:.0} images/s", summary.steps, summary.images_per_second);
    let report = write_run_report(&args.out, &args.device, args.frames, &CentreArgs::depth(), None)?;
    println!(
        "3/3 held-out synthetic test set ({} frames), centres from the depth as a user has them:",
        args.frames
    );
    print!("{}", report.evaluation.table());
    if let Some(e) = report.centre_error {
        println!(
            "    hand centres: {:.1} mm median, {:.1} mm p90 from the palm centre",
            e.median_mm, e.p90_mm
        );
    }
    if let Some(real) = &report.real {
        println!("    {} (a check, not a target)", real.line());
    }
    println!(
        "report: {} (table.txt, success_max.png, per_joint.png, training_curve.png, predictions.png)",
        report.dir.display()
    );
    Ok(())
}
