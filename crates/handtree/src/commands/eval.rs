//! `handtree eval`: the field's protocol on result files, with a table, JSON and figures.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use handtree_core::Dataset;
use handtree_data::Sensor;
use handtree_eval::{JointSubset, Prediction, evaluate, evaluate_in};

use crate::commands::centres::CentreArgs;
use crate::commands::device::DeviceArg;
use crate::commands::model_arg::ModelArg;
use crate::commands::run_report::write_run_report;
use crate::project_data::project_data_dir;

/// Arguments of `handtree eval`.
#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Dataset: camera and joint layout of the files (nyu, icvl, msra, hands2017, synth).
    /// Without it (and without --model), the shipped model is scored.
    #[arg(long)]
    dataset: Option<Dataset>,
    /// A trained run: score it on its held-out set and write RUN/report/ (or --out). Without
    /// it and without --dataset: the shipped model (models/handtree-synth-v1), its report
    /// written to --out (default out/eval-handtree-synth-v1).
    #[arg(long, conflicts_with_all = ["gt", "preds", "dataset"])]
    model: Option<PathBuf>,
    /// Held-out samples scored with --model.
    #[arg(long, default_value_t = 1000)]
    frames: usize,
    /// Device for --model.
    #[command(flatten)]
    device: DeviceArg,
    /// Hand centres of the held-out frames for --model (default: the run's own, from the depth).
    #[command(flatten)]
    centres: CentreArgs,
    /// Ground-truth file (uvd). Default: the dataset's test ground truth in the project's data/.
    #[arg(long)]
    gt: Option<PathBuf>,
    /// A prediction file, `FILE` or `NAME=FILE`; repeat for several methods.
    /// Default: every published result file in the project's data/<dataset>/results.
    #[arg(long = "pred", value_name = "[NAME=]FILE")]
    preds: Vec<String>,
    /// With --pred: score the published result files of data/<dataset>/results too, so that
    /// the given methods stand in the field's table.
    #[arg(long, requires = "preds")]
    with_published: bool,
    /// The camera the --gt and --pred files' uvd are in, where it is not --dataset's: a camera
    /// file as `predict --camera` takes (fx, fy, cx, cy in pixels); its intrinsics turn uvd into
    /// mm. --dataset still names the joints (`synth`: the canonical 21).
    #[arg(long, requires_all = ["gt", "preds"], conflicts_with_all = ["model", "with_published"])]
    camera: Option<PathBuf>,
    /// Joints to score: all, or paper11 (the paper's 11 NYU joints).
    #[arg(long, default_value = "all")]
    joints: JointSubset,
    /// Output folder for evaluation.json, table.txt and the PNG figures.
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Runs `handtree eval`.
pub fn run(args: EvalArgs) -> Result<()> {
    if args.model.is_some() || args.dataset.is_none() {
        if !args.preds.is_empty() || args.gt.is_some() {
            bail!("--pred and --gt score result files: give their --dataset");
        }
        let run = ModelArg { model: args.model.clone(), ..ModelArg::default() }.resolve()?;
        let out = match (&args.out, &args.model) {
            (Some(out), _) => Some(out.clone()),
            (None, None) => Some(PathBuf::from("out/eval-handtree-synth-v1")),
            (None, Some(_)) => None,
        };
        let report = write_run_report(&run, &args.device, args.frames, &args.centres, out.as_deref())?;
        print!("{}", report.evaluation.table());
        if let (Some(fp32), Some(m)) = (report.fp32_mean_mm, report.evaluation.methods.first()) {
            println!(
                "fp32 on the same frames: {fp32:.3} mm (int8 - fp32: {:+.3} mm)",
                m.mean_error_mm - fp32
            );
        }
        if let Some(e) = report.centre_error {
            println!(
                "centres ({}): {:.1} mm median, {:.1} mm p90 from the labels' palm centres",
                report.strategy, e.median_mm, e.p90_mm
            );
        }
        if let Some(real) = &report.real {
            println!("{} (a check, not a target)", real.line());
        }
        println!("wrote {}", report.dir.display());
        return Ok(());
    }
    let dataset = args.dataset.expect("without --dataset the model branch ran");
    let gt = match args.gt {
        Some(gt) => gt,
        None => default_ground_truth(dataset)?,
    };
    let preds: Vec<Prediction> = if args.preds.is_empty() {
        default_predictions(dataset)?
    } else {
        let mut given: Vec<Prediction> = args.preds.iter().map(|a| Prediction::from_arg(a)).collect();
        if args.with_published {
            given.extend(default_predictions(dataset)?);
        }
        given
    };
    let eval = match &args.camera {
        Some(file) => {
            let camera = Sensor::read(file)?.camera();
            println!(
                "uvd in {}: fx {} fy {} cx {} cy {}",
                file.display(),
                camera.fx,
                camera.fy,
                camera.cx,
                camera.cy
            );
            evaluate_in(dataset, camera, &gt, &preds, args.joints)?
        }
        None => evaluate(dataset, &gt, &preds, args.joints)?,
    };
    print!("{}", eval.table());
    let out = args.out.unwrap_or_else(|| PathBuf::from("out").join(format!("eval-{dataset}")));
    let written = eval.write_report(&out)?;
    println!("wrote {} files to {}", written.len(), out.display());
    Ok(())
}

fn dataset_dir(dataset: Dataset) -> Result<PathBuf> {
    let data = project_data_dir()
        .context("no --gt/--pred given and no data/ folder of the project found (set HANDTREE_DATA)")?;
    Ok(data.join(dataset.name()))
}

fn default_ground_truth(dataset: Dataset) -> Result<PathBuf> {
    let path = dataset_dir(dataset)?.join(format!("{dataset}_test_groundtruth_label.txt"));
    if !path.is_file() {
        bail!("{}: default ground truth not found; pass --gt", path.display());
    }
    Ok(path)
}

fn default_predictions(dataset: Dataset) -> Result<Vec<Prediction>> {
    let dir = dataset_dir(dataset)?.join("results");
    let mut files =
        list_txt(&dir).with_context(|| format!("{}: cannot list results; pass --pred", dir.display()))?;
    files.sort();
    if files.is_empty() {
        bail!("{}: no result files; pass --pred", dir.display());
    }
    Ok(files.iter().map(|p| Prediction::from_arg(&p.to_string_lossy())).collect())
}

fn list_txt(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir)? {
        let path = entry?.path();
        if path.extension().is_some_and(|e| e == "txt") {
            out.push(path);
        }
    }
    Ok(out)
}
