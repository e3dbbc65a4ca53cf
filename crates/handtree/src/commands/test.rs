//! `handtree test`: a trained run on a dataset's test split, as the field runs its methods: the
//! split's frames in the field's order (no labels read), centred from the depth or by the
//! field's centres file, and the field's result file written (uvd per evaluated joint, one line
//! per frame), ready for `handtree eval` beside the published files.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use handtree_core::Dataset;
use handtree_data::{CentreStrategy, test_frames};
use handtree_eval::PoseTable;
use handtree_model::inference::Predictor;

use crate::commands::camera::CameraArg;
use crate::commands::centres::CentreArgs;
use crate::commands::device::DeviceArg;
use crate::commands::hand_arg::HandArg;
use crate::commands::model_arg::ModelArg;
use crate::commands::predict::predict_files;

/// Arguments of `handtree test`.
#[derive(Args, Debug)]
pub struct TestArgs {
    /// The trained model.
    #[command(flatten)]
    model: ModelArg,
    /// The dataset whose test split and protocol to use.
    #[arg(long)]
    dataset: Dataset,
    /// The dataset's root folder (NYU: holds test/; ICVL: Testing/; MSRA: P0..P8; HANDS2017:
    /// frame/).
    #[arg(long)]
    root: PathBuf,
    /// The frames' camera, where it is not the dataset's (a copy recorded with another sensor).
    #[command(flatten)]
    camera: CameraArg,
    /// The hand in the frames (the datasets' are right hands).
    #[command(flatten)]
    hand: HandArg,
    /// MSRA: the subject held out (0-8).
    #[arg(long)]
    test_subject: Option<usize>,
    /// Hand centres: from the depth (default), or the field's centres file (one line per frame
    /// of the whole test split: REN's uvd, V2V-PoseNet's xyz).
    #[command(flatten)]
    centres: CentreArgs,
    /// The result file to write.
    #[arg(long)]
    out: PathBuf,
    /// Device.
    #[command(flatten)]
    device: DeviceArg,
}

/// Runs `handtree test`.
pub fn run(args: TestArgs) -> Result<()> {
    if args.test_subject.is_some() && args.dataset != Dataset::Msra {
        bail!("--test-subject applies to MSRA's leave-one-subject-out protocol only");
    }
    let model = args.model.resolve()?;
    let frames = test_frames(args.dataset, &args.root, args.test_subject)?;
    let reader = args.camera.resolve(Some(args.dataset))?;
    let camera = reader.camera();
    let last_line = frames.iter().map(|f| f.line).max().unwrap_or(0);
    let centres = args.centres.resolve(&camera, Some(last_line))?;
    if centres.strategy == CentreStrategy::GroundTruth {
        bail!("test reads no labels: --centre ground-truth is for eval --model");
    }
    let predictor = Predictor::load(&model, args.device.device()?, args.device.engine)
        .with_context(|| format!("{}: cannot load the run", model.display()))?
        .with_hand(args.hand.hand);
    let predictor = args.model.apply(predictor);
    let wanted = args.dataset.eval_layout();
    let (layout, selection) = predictor.model().output_layout(wanted);
    if layout != wanted {
        bail!(
            "{}: the run predicts {} joints ({}); {}'s result files hold its {} evaluated joints ({wanted}): \
             use the shipped model (no --model), or train on joints that include them (handtree train \
             --joints union24 ..., or --dataset {} ...)",
            model.display(),
            predictor.model().joint_count(),
            predictor.model().config.model.joints,
            args.dataset,
            wanted.len(),
            args.dataset
        );
    }
    // A centres file has a line per frame of the whole split: pick each listed frame's line.
    let given = centres.given.map(|c| frames.iter().map(|f| c[f.line - 1]).collect());
    let localiser = predictor.model().localiser_for(centres.strategy, given)?;
    let paths: Vec<PathBuf> = frames.iter().map(|f| f.path.clone()).collect();
    let predictions = predict_files(&predictor, &reader, &paths, &localiser)?;
    let uvd: Vec<[f64; 3]> =
        predictions.iter().flat_map(|p| selection.iter().map(|&j| camera.xyz_to_uvd(p.joints[j]))).collect();
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    }
    PoseTable::new(selection.len(), uvd).write(&args.out)?;
    println!(
        "{}: {} frames of {}'s test split, {} joints each (centres: {}{}); wrote {}",
        model.display(),
        predictions.len(),
        args.dataset,
        selection.len(),
        centres.strategy,
        if centres.strategy == CentreStrategy::Depth && localiser.refines() { ", refined" } else { "" },
        args.out.display()
    );
    Ok(())
}
