//! `handtree predict`: a trained run on depth frames: the 21 canonical joints per frame in the
//! field's uvd format, and a picture of each crop with the predicted skeleton.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use handtree_core::{CentreParams, Crop, CropTransform, Dataset, JOINT_COUNT, estimate_centre, write_atomic};
use handtree_data::{CentreFormat, read_centres, read_depth};
use handtree_eval::PoseTable;
use handtree_eval::overlay::{crop_with_skeleton, png_bytes};
use handtree_model::inference::Predictor;

use crate::commands::device::DeviceArg;

/// Arguments of `handtree predict`.
#[derive(Args, Debug)]
pub struct PredictArgs {
    /// The trained run folder.
    #[arg(long)]
    model: PathBuf,
    /// Depth frames (in --dataset's file format).
    #[arg(long, num_args = 1.., required = true)]
    input: Vec<PathBuf>,
    /// File format and camera of the frames.
    #[arg(long, default_value = "synth")]
    dataset: Dataset,
    /// Hand centres, one line per input frame in order; default: estimated from each frame.
    #[arg(long)]
    centres: Option<PathBuf>,
    /// Coordinates of the centres file.
    #[arg(long, default_value = "uvd", value_parser = ["uvd", "xyz"])]
    centres_format: String,
    /// Output folder: predictions_uvd.txt and one overlay PNG per frame.
    #[arg(long, default_value = "out/predict")]
    out: PathBuf,
    /// Device.
    #[command(flatten)]
    device: DeviceArg,
}

/// Runs `handtree predict`.
pub fn run(args: PredictArgs) -> Result<()> {
    let predictor = Predictor::load(&args.model, args.device.device()?)?;
    let spec = predictor.crop_spec();
    let camera = args.dataset.camera();
    let centres = match &args.centres {
        Some(p) => {
            let format = if args.centres_format == "xyz" { CentreFormat::Xyz } else { CentreFormat::Uvd };
            let c = read_centres(p, format, &camera)?;
            if c.len() < args.input.len() {
                bail!("{}: {} centres for {} frames", p.display(), c.len(), args.input.len());
            }
            Some(c)
        }
        None => None,
    };
    // Read and crop every frame first, so that bad input stops before anything is written.
    let mut crops = Vec::with_capacity(args.input.len());
    for (i, path) in args.input.iter().enumerate() {
        let depth = read_depth(args.dataset, path)?;
        let centre = match &centres {
            Some(c) => c[i].with_context(|| format!("no centre for frame {} ({})", i + 1, path.display()))?,
            None => estimate_centre(&depth, &camera, &CentreParams::default())
                .with_context(|| format!("{}: cannot estimate the hand centre", path.display()))?,
        };
        crops.push(Crop::new(&depth, CropTransform::new(camera, centre, spec)?));
    }
    let refs: Vec<&Crop> = crops.iter().collect();
    let joints = predictor.predict(&refs);
    std::fs::create_dir_all(&args.out).with_context(|| format!("{}: cannot create", args.out.display()))?;
    let mut uvd = Vec::with_capacity(joints.len() * JOINT_COUNT);
    for ((path, crop), j) in args.input.iter().zip(&crops).zip(&joints) {
        uvd.extend(j.iter().map(|&p| camera.xyz_to_uvd(p)));
        let name =
            path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "frame".into());
        let img = crop_with_skeleton(crop, j, Dataset::Synth, 3, &name);
        write_atomic(&args.out.join(format!("{name}_overlay.png")), &png_bytes(&img))?;
    }
    PoseTable::new(JOINT_COUNT, uvd).write(&args.out.join("predictions_uvd.txt"))?;
    println!(
        "predicted {} frames; wrote {}/predictions_uvd.txt and overlays",
        joints.len(),
        args.out.display()
    );
    Ok(())
}
