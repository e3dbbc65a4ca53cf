//! `handtree predict`: a trained run on depth frames: per frame the joints in the field's uvd
//! format (the evaluated joints of `--dataset` where the run predicts them, else the run's own
//! layout), and a picture of each crop with the predicted skeleton. Frames are a dataset's
//! (`--dataset`) or a camera's own files (`--camera`, or neither: PNGs read by what they hold).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use handtree_core::{Dataset, write_atomic};
use handtree_data::CentreStrategy;
use handtree_eval::PoseTable;
use handtree_eval::overlay::{crop_with_skeleton, png_bytes};
use handtree_model::inference::{Prediction, Predictor};
use handtree_model::localiser::Localiser;

use crate::commands::camera::{CameraArg, FrameCamera};
use crate::commands::centres::CentreArgs;
use crate::commands::device::DeviceArg;
use crate::commands::hand_arg::HandArg;
use crate::commands::model_arg::ModelArg;

/// Arguments of `handtree predict`.
#[derive(Args, Debug)]
pub struct PredictArgs {
    /// The trained model.
    #[command(flatten)]
    model: ModelArg,
    /// Depth frames: in --dataset's file format, or as a camera's software writes them.
    #[arg(long, num_args = 1.., required = true)]
    input: Vec<PathBuf>,
    /// The dataset the frames come from: its file format and camera, and its evaluated joints
    /// in the output (without it: the run's own joints).
    #[arg(long)]
    dataset: Option<Dataset>,
    /// The frames' camera.
    #[command(flatten)]
    camera: CameraArg,
    /// The hand in the frames.
    #[command(flatten)]
    hand: HandArg,
    /// Hand centres: from the depth (default) or a file; no labels are read, so there is no
    /// ground-truth choice here.
    #[command(flatten)]
    centres: CentreArgs,
    /// Output folder: predictions_uvd.txt and one overlay PNG per frame.
    #[arg(long, default_value = "out/predict")]
    out: PathBuf,
    /// Device.
    #[command(flatten)]
    device: DeviceArg,
}

/// Frames read and predicted at once.
const CHUNK: usize = 64;

/// Predicts the depth files `paths` (read and cropped as `frames` says), centred by
/// `localiser` (file centres: one per path, in order), reading and predicting in chunks.
pub fn predict_files(
    predictor: &Predictor,
    frames: &FrameCamera,
    paths: &[PathBuf],
    localiser: &Localiser<'_>,
) -> Result<Vec<Prediction>> {
    let camera = frames.camera();
    let mut predictions = Vec::with_capacity(paths.len());
    for (c, chunk) in paths.chunks(CHUNK).enumerate() {
        let depths = chunk.iter().map(|p| frames.read(p)).collect::<Result<Vec<_>, _>>()?;
        let refs: Vec<_> = depths.iter().collect();
        let p = predictor
            .predict_frames((c * CHUNK) as u64, &refs, &camera, localiser)
            .map_err(|(k, e)| anyhow::anyhow!("{}: {e}", chunk[k].display()))?;
        predictions.extend(p);
    }
    Ok(predictions)
}

/// Runs `handtree predict`.
pub fn run(args: PredictArgs) -> Result<()> {
    let model = args.model.resolve()?;
    let frames = args.camera.resolve(args.dataset)?;
    let camera = frames.camera();
    let centres = args.centres.resolve(&camera, Some(args.input.len()))?;
    let predictor = args
        .model
        .apply(Predictor::load(&model, args.device.device()?, args.device.engine)?.with_hand(args.hand.hand));
    if centres.strategy == CentreStrategy::GroundTruth {
        bail!("predict reads no labels: --centre ground-truth is for eval --model");
    }
    let localiser = predictor.model().localiser_for(centres.strategy, centres.given)?;
    // Predict everything first, so that bad input stops before anything is written.
    let predictions = predict_files(&predictor, &frames, &args.input, &localiser)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("{}: cannot create", args.out.display()))?;
    let own = predictor.model().config.model.joints;
    let (layout, selection) = predictor.model().output_layout(args.dataset.map_or(own, Dataset::eval_layout));
    let mut uvd = Vec::with_capacity(predictions.len() * selection.len());
    for (path, p) in args.input.iter().zip(&predictions) {
        uvd.extend(selection.iter().map(|&j| camera.xyz_to_uvd(p.joints[j])));
        let name =
            path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "frame".into());
        let img = crop_with_skeleton(&p.crop, &p.joints, own, 3, &name);
        write_atomic(&args.out.join(format!("{name}_overlay.png")), &png_bytes(&img))?;
    }
    PoseTable::new(selection.len(), uvd).write(&args.out.join("predictions_uvd.txt"))?;
    println!(
        "predicted {} frames (centres: {}{}); wrote {}/predictions_uvd.txt ({} joints, {layout}) and overlays",
        predictions.len(),
        centres.strategy,
        if centres.strategy == CentreStrategy::Depth && localiser.refines() { ", refined" } else { "" },
        args.out.display(),
        selection.len()
    );
    Ok(())
}
