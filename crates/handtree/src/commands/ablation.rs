//! `handtree ablation`: the paper's ablation study (section "Ablation study") rerun on the
//! synthetic data: every method trained from scratch for the same number of steps (the budget),
//! each scored on the same held-out set, one table (Markdown and JSON) and one set of charts.
//! Resumable per method: finished methods are kept, interrupted ones continue.

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use clap::builder::{PossibleValuesParser, TypedValueParser};
use handtree_core::{JointLayout, Skeleton, write_atomic};
use handtree_data::synth::protocol::Protocol;
use handtree_eval::plot::{Series, success_chart};
use handtree_eval::{Evaluation, MethodScore, default_thresholds, success_rate};
use handtree_model::config::{Preset, Variant};
use handtree_model::held_out::HeldOut;
use handtree_model::held_out::batch_spec;
use handtree_model::network::parameter_count;
use handtree_model::run_dir::RunDir;
use handtree_model::sources::RunFrames;
use handtree_model::train::train;
use handtree_model::{DataConfig, RunConfig};

use crate::commands::device::DeviceArg;
use crate::commands::train::{Progress, preset_arg};

/// The methods of the paper's ablation that this command trains (labels: [`Variant::label`]).
/// Method 7 is method 6 with the palm joints taken from the viewpoint: one trained network,
/// scored both ways (rows 6 and 7).
pub const METHODS: [Variant; 8] = [
    Variant::M1Local,
    Variant::M2Palm,
    Variant::M3Constraint,
    Variant::M4Fusion,
    Variant::M5Aug,
    Variant::M7Palm,
    Variant::SingleChannel,
    Variant::FcBranching,
];

/// Images per second of the `cpu` tree that the budget is planned with (measured by
/// `handtree bench` on 2 cores: 198 fed by the data pipeline).
const PLANNED_IMAGES_PER_S: f64 = 200.0;

/// Planned time per image of a method relative to the cpu tree, from its conv multiply-adds:
/// 0.27 + 0.73 x (its / the tree's), fitted to the measured speeds of the tree, the
/// single-channel and the FC-branching networks. The plan depends on the configurations only,
/// so the steps, and the table, are the same on every rerun.
fn relative_cost(config: &RunConfig, tree_flops: f64) -> f64 {
    let layout = handtree_model::network::TreeLayout::new(&config.model).expect("a valid model");
    0.27 + 0.73 * layout.conv_flops(config.model.input_size, config.model.feature) / tree_flops
}

/// Arguments of `handtree ablation`.
#[derive(Args, Debug)]
pub struct AblationArgs {
    /// Preset every method starts from.
    #[arg(long, default_value = "cpu", value_parser = preset_arg())]
    preset: Preset,
    /// Total minutes for all methods (training is planned at 200 images/s; 15 % is kept for
    /// the evaluation). Each method gets the same number of steps.
    #[arg(long, default_value_t = 40.0)]
    budget: f64,
    /// Folder of the study (one run folder per method, the table and the charts).
    #[arg(long, default_value = "runs/ablation")]
    out: PathBuf,
    /// Held-out samples every method is scored on.
    #[arg(long, default_value_t = 1000)]
    frames: usize,
    /// Seed of every method's training (weights, data stream); default: the preset's. The
    /// held-out set stays the same for every seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Steps per method instead of the plan from the budget (to add methods or seeds to an
    /// earlier study at its step count).
    #[arg(long)]
    steps: Option<usize>,
    /// Train on a finite set: the first N frames of the synthetic stream, cycled (as a dataset
    /// of N frames is; the augmentation still draws afresh on every pass). Default: the endless
    /// stream.
    #[arg(long)]
    train_frames: Option<usize>,
    /// How the held-out hands differ from the training hands: `standard` (one distribution),
    /// `cross-subject` (other shapes, pose styles and views, as NYU's test subjects differ from
    /// its training subject), `synthetichand` (one subject, every viewpoint).
    #[arg(long, default_value = "standard", value_parser = protocol_arg())]
    protocol: Protocol,
    /// Only these methods (comma-separated variant names); default: all.
    #[arg(long, value_delimiter = ',')]
    methods: Vec<String>,
    /// Training arithmetic of every method (default: the preset's, `auto` for cpu): `fp32` to
    /// extend a study that was trained in fp32.
    #[arg(long, value_parser = crate::commands::train::precision_arg())]
    precision: Option<handtree_model::Precision>,
    /// A setting of every method's configuration, `KEY=VALUE` (a dotted path of config.toml,
    /// as `handtree train --set`): to measure one decision against an earlier study at its
    /// settings, e.g. `--set augment.palm_stretch=each_axis`. Applied last, so it also wins
    /// over the study's own settings (`--set train.minutes=0` lifts the time cap). Recorded in
    /// ablation.json.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Device.
    #[command(flatten)]
    device: DeviceArg,
}

/// `--protocol`: the names of [`Protocol::ALL`].
fn protocol_arg() -> impl TypedValueParser<Value = Protocol> {
    PossibleValuesParser::new(Protocol::ALL.map(Protocol::name)).map(|s| s.parse().expect("a listed name"))
}

/// One method's row.
#[derive(serde::Serialize)]
struct Row {
    /// The protocol of the study (see `handtree_data::synth::protocol`).
    protocol: String,
    method: String,
    label: String,
    seed: u64,
    /// Steps the method's training actually ran (fewer than planned where the time cap
    /// stopped it).
    steps: usize,
    mean_error_mm: f64,
    success_20mm: f64,
    success_40mm: f64,
    palm_mean_error_mm: f64,
    images_per_s: f64,
    /// Minutes its training took (all sessions of the run, from its metrics log).
    train_minutes: f64,
    parameters: i64,
    /// The `--set` overrides every method was trained with (empty: the preset's settings).
    settings: Vec<String>,
}

/// Runs `handtree ablation`.
pub fn run(args: AblationArgs) -> Result<()> {
    let device = args.device.device()?;
    let methods: Vec<Variant> = if args.methods.is_empty() {
        METHODS.to_vec()
    } else {
        let mut m = Vec::new();
        for name in &args.methods {
            let known = || Variant::ALL.map(Variant::name).join(", ");
            let found = Variant::ALL
                .into_iter()
                .find(|v| v.name() == name)
                .with_context(|| format!("unknown method {name:?} (known: {})", known()))?;
            m.push(found);
        }
        // Method 7's network is method 6's, scored both ways: asked for both, it trains once.
        if m.contains(&Variant::M7Palm) {
            m.retain(|v| *v != Variant::M6Aug);
        }
        m
    };
    if args.budget.is_nan() || args.budget <= 0.0 {
        bail!("--budget must be positive");
    }
    if args.train_frames == Some(0) || args.steps == Some(0) || args.frames == 0 {
        bail!("--train-frames, --steps and --frames must be at least 1");
    }
    let base = RunConfig::preset(args.preset);
    // Every method's configuration, checked before anything is written.
    let mut configs = Vec::new();
    for &variant in &methods {
        let mut config = base.clone().with_variant(variant)?;
        if let Some(seed) = args.seed {
            config.train.seed = seed;
        }
        if let Some(p) = args.precision {
            config.train.precision = p;
        }
        let mut config = config.with_overrides(&args.sets)?;
        match &mut config.data {
            DataConfig::Synth { repeat, protocol, .. } => {
                *protocol = args.protocol;
                if let Some(n) = args.train_frames {
                    *repeat = n;
                }
            }
            _ => bail!("the preset {} does not train on synthetic data", args.preset.name()),
        }
        configs.push(config);
    }
    let tree = handtree_model::network::TreeLayout::new(&base.model).expect("a valid preset");
    let tree_flops = tree.conv_flops(base.model.input_size, base.model.feature);
    let costs: Vec<f64> = configs.iter().map(|c| relative_cost(c, tree_flops)).collect();
    // 85 % of the budget trains, shared so that every method runs the same steps.
    let tree_minutes = args.budget * 0.85 / costs.iter().sum::<f64>();
    let steps = args
        .steps
        .unwrap_or(((tree_minutes * 60.0 * PLANNED_IMAGES_PER_S / base.train.batch as f64) as usize).max(20));
    // The tree's planned minutes for the steps actually run (they differ from the budget's
    // share when --steps is given).
    let tree_minutes_for_steps = (steps * base.train.batch) as f64 / PLANNED_IMAGES_PER_S / 60.0;
    println!(
        "ablation: {} methods x {steps} steps of {} (planned {:.1} min for the tree at {PLANNED_IMAGES_PER_S} images/s), scored on {} held-out frames",
        methods.len(),
        base.train.batch,
        tree_minutes_for_steps,
        args.frames
    );
    std::fs::create_dir_all(&args.out)?;
    let start = std::time::Instant::now();
    let thresholds = default_thresholds();
    let (mut scores, mut rows, mut palm_curves) = (Vec::new(), Vec::new(), Vec::new());
    // Every method, of every seed, is scored on the same frames (the preset seed's held-out
    // stream; a training stream of another seed is independent of it), each centred by its own
    // run's test-time centres, as a user would run it.
    let held_out_frames = {
        let mut c = configs[0].clone();
        c.train.seed = base.train.seed;
        RunFrames::open(&c)?.held_out
    };
    let mut train_total = 0.0;
    let mut centre_from: Option<RunDir> = None;
    for ((&variant, mut config), cost) in methods.iter().zip(configs).zip(&costs) {
        let label = variant.label();
        config.train.steps = steps;
        config.train.lr_steps = vec![steps * 3 / 4];
        // A safety cap for slow machines; the step count stays the plan.
        config.train.minutes = tree_minutes_for_steps * cost * 3.0;
        // --set comes last: `--set train.minutes=0` lifts the cap (for studies measured beside
        // other work, whose results must not depend on the machine's load).
        let config = config.with_overrides(&args.sets)?;
        let dir = args.out.join(variant.name());
        let run = RunDir::new(&dir);
        if !run.model().is_file() {
            // Every method of a study trains on the same data with the same seed: the centre
            // network is trained once and copied (train() keeps it only if its key matches).
            if let Some(from) = centre_from.as_ref().filter(|_| !run.centre_report().is_file()) {
                std::fs::create_dir_all(&dir)?;
                for (a, b) in
                    [(from.centre_net(), run.centre_net()), (from.centre_report(), run.centre_report())]
                {
                    if a.is_file() {
                        std::fs::copy(&a, &b)
                            .with_context(|| format!("{} -> {}", a.display(), b.display()))?;
                    }
                }
            }
            let resume = run.checkpoint().is_file();
            println!("{label}: training{}", if resume { " (resuming)" } else { "" });
            train(&dir, &config, resume, device, &mut Progress::new())?;
        } else {
            println!("{label}: trained earlier, kept");
        }
        centre_from.get_or_insert_with(|| run.clone());
        let model = args.device.load(&dir)?;
        let set = &HeldOut::build(
            &*held_out_frames,
            args.frames,
            &model.localiser(),
            &batch_spec(&model.config, model.template.clone()),
        )?;
        let (images_per_s, train_minutes, steps_done) = match run.metrics_points().last() {
            Some(p) => (p.images as f64 / p.seconds, p.seconds / 60.0, p.step),
            None => (f64::NAN, f64::NAN, 0),
        };
        if steps_done < steps {
            eprintln!(
                "warning: {label} stopped at step {steps_done} of {steps} (the study's time cap: rerun with \
                 `--set train.minutes=0` on a loaded machine); its row says so"
            );
        }
        train_total += train_minutes;
        // Method 7's network is method 6's: score it with the palm from the fused pose first.
        let mut model = model;
        let mut ways = vec![(label.to_string(), model.config.model.palm_from_viewpoint)];
        if model.config.model.palm_from_viewpoint {
            ways.insert(0, (Variant::M6Aug.label().to_string(), false));
        }
        for (label, palm_from_viewpoint) in ways {
            model.config.model.palm_from_viewpoint = palm_from_viewpoint;
            let errors = model.score(set).errors;
            let score = MethodScore::from_errors(&label, &dir, &errors, &thresholds);
            let palm = errors.select(&Skeleton::PALM);
            palm_curves.push((label.clone(), success_rate(palm.frame_max(), &thresholds)));
            rows.push(Row {
                protocol: args.protocol.name().to_string(),
                method: variant.name().to_string(),
                label: label.clone(),
                seed: model.config.train.seed,
                steps: steps_done,
                mean_error_mm: score.mean_error_mm,
                success_20mm: score.success_max_at(&thresholds, 20.0).unwrap_or(f64::NAN),
                success_40mm: score.success_max_at(&thresholds, 40.0).unwrap_or(f64::NAN),
                palm_mean_error_mm: palm.mean(),
                images_per_s,
                train_minutes,
                parameters: parameter_count(&model.vs),
                settings: args.sets.clone(),
            });
            println!("{label}: {:.2} mm", score.mean_error_mm);
            scores.push(score);
        }
    }
    let eval = Evaluation::from_scores("synth", JointLayout::Canonical21, &args.out.join("held-out"), scores);
    let report = args.out.join("report");
    eval.write_report(&report)?;
    // Palm joints: regressed as joints (methods without the viewpoint) against taken from it (7).
    let palm_series: Vec<Series<'_>> =
        palm_curves.iter().map(|(l, c)| Series { label: l, values: c }).collect();
    let png = success_chart(
        "Palm joints: worst palm-joint error",
        "Maximum allowed distance to GT (mm)",
        &thresholds,
        &palm_series,
    )?;
    write_atomic(&report.join("palm_joints.png"), &png)?;

    let mut md = String::from(
        "| method | mean error (mm) | SR@20 mm | SR@40 mm | palm joints (mm) | train images/s | parameters |\n|---|---|---|---|---|---|---|\n",
    );
    for r in &rows {
        let _ = writeln!(
            md,
            "| {} | {:.2} | {:.1} % | {:.1} % | {:.2} | {:.0} | {} |",
            r.label,
            r.mean_error_mm,
            100.0 * r.success_20mm,
            100.0 * r.success_40mm,
            r.palm_mean_error_mm,
            r.images_per_s,
            r.parameters
        );
    }
    let _ = writeln!(
        md,
        "\n{} steps of {} per method ({} images) on {}, seed {}, held-out set: {} synthetic frames, protocol {}{}. Budget {:.1} min: \
         training took {:.1} min (all methods, all sessions), this invocation {:.1} min (scoring and \
         charts included).",
        steps,
        base.train.batch,
        steps * base.train.batch,
        match args.train_frames {
            Some(n) => format!("a finite set of {n} training frames"),
            None => "the endless synthetic stream".to_string(),
        },
        args.seed.unwrap_or(base.train.seed),
        args.frames,
        args.protocol,
        if args.sets.is_empty() { String::new() } else { format!(", settings {}", args.sets.join(" ")) },
        args.budget,
        train_total,
        start.elapsed().as_secs_f64() / 60.0
    );
    write_atomic(&args.out.join("ablation.md"), md.as_bytes())?;
    write_atomic(&args.out.join("ablation.json"), serde_json::to_string_pretty(&rows)?.as_bytes())?;
    print!("{md}");
    println!("wrote {} (ablation.md, ablation.json, report/)", args.out.display());
    Ok(())
}
