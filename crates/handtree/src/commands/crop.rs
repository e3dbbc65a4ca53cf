//! `handtree crop`: one frame through the data path (read, hand centre, cube crop), written as
//! a picture with the labelled joints and skeleton drawn on it.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use handtree_core::{CentreParams, Crop, CropSpec, CropTransform, Dataset, estimate_centre, write_atomic};
use handtree_data::{CentreFormat, read_centres, read_depth};
use handtree_eval::PoseTable;
use handtree_eval::overlay::{crop_picture, crop_with_skeleton, png_bytes};

use crate::project_data::project_data_dir;
use handtree_model::Device;
use handtree_model::model::Model;
use handtree_model::run_dir::RunDir;

/// Arguments of `handtree crop`.
#[derive(Args, Debug)]
pub struct CropArgs {
    /// Dataset: file format, camera and joint layout (nyu, icvl, msra).
    #[arg(long)]
    dataset: Dataset,
    /// The depth frame (NYU PNG, ICVL 16-bit PNG or MSRA .bin).
    #[arg(long)]
    frame: PathBuf,
    /// 1-based line of the labels file holding this frame's joints (and of the centres file).
    #[arg(long)]
    label: Option<usize>,
    /// Labels in the field's uvd format. Default: the dataset's test ground truth in the project's data/.
    #[arg(long)]
    labels: Option<PathBuf>,
    /// Hand centres file (one line per frame); default: estimate the centre from the frame.
    #[arg(long)]
    centres: Option<PathBuf>,
    /// Coordinates of the centres file: uvd (REN's) or xyz (V2V's).
    #[arg(long, default_value = "uvd", value_parser = ["uvd", "xyz"])]
    centres_format: String,
    /// A trained run: without --centres, its depth-only centre refined by its centre network
    /// (what predict uses) instead of the bare estimate.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Cube edge in mm (default: the dataset's usual cube).
    #[arg(long)]
    cube: Option<f64>,
    /// Output side S in pixels.
    #[arg(long, default_value_t = 192)]
    size: usize,
    /// Output picture (PNG, the crop enlarged 3x).
    #[arg(long, default_value = "out/crop.png")]
    out: PathBuf,
}

/// Runs `handtree crop`.
pub fn run(args: CropArgs) -> Result<()> {
    let dataset = args.dataset;
    let camera = dataset.camera();
    let depth = read_depth(dataset, &args.frame)?;
    let line = args.label;
    let centre = match (&args.centres, line) {
        (Some(path), Some(line)) => {
            let format = if args.centres_format == "xyz" { CentreFormat::Xyz } else { CentreFormat::Uvd };
            let centres = read_centres(path, format, &camera)?;
            let c = centres.get(line - 1).with_context(|| format!("{}: no line {line}", path.display()))?;
            c.with_context(|| format!("{}:{line}: no centre for this frame", path.display()))?
        }
        (Some(_), None) => bail!("--centres needs --label to pick the frame's line"),
        (None, _) => {
            let estimate = estimate_centre(&depth, &camera, &CentreParams::default())
                .with_context(|| format!("{}: cannot estimate the hand centre", args.frame.display()))?;
            match &args.model {
                Some(run) => {
                    let model = Model::load(&RunDir::new(run), Device::Cpu)
                        .with_context(|| format!("{}: cannot load the run", run.display()))?;
                    println!("estimate: x {:.1} y {:.1} z {:.1} mm", estimate[0], estimate[1], estimate[2]);
                    model.localiser().centre(0, &depth, &[], &camera).with_context(|| {
                        format!("{}: cannot estimate the hand centre", args.frame.display())
                    })?
                }
                None => estimate,
            }
        }
    };
    let spec = CropSpec { cube_mm: args.cube.unwrap_or(dataset.default_cube_mm()), size: args.size };
    if !(spec.cube_mm > 0.0 && spec.size >= 8) {
        bail!("--cube must be positive and --size at least 8");
    }
    let t = CropTransform::new(camera, centre, spec)?;
    let crop = Crop::new(&depth, t);
    let mut img = crop_picture(crop.depth(), crop.hand_mask(), spec.size, (spec.cube_mm / 2.0) as f32, 3);
    println!("centre: x {:.1} y {:.1} z {:.1} mm", centre[0], centre[1], centre[2]);
    if let Some(line) = line {
        let labels = match args.labels {
            Some(p) => p,
            None => project_data_dir()
                .context("no --labels given and no data/ folder of the project found (set HANDTREE_DATA)")?
                .join(dataset.name())
                .join(format!("{dataset}_test_groundtruth_label.txt")),
        };
        let eval_joints = dataset.eval_joints();
        let table = PoseTable::read(&labels, eval_joints.len())?;
        if line == 0 || line > table.frames() {
            bail!("{}: --label {line} is outside 1..={}", labels.display(), table.frames());
        }
        let xyz: Vec<[f64; 3]> = table.frame(line - 1).iter().map(|&uvd| camera.uvd_to_xyz(uvd)).collect();
        let joints: Vec<[f64; 3]> = xyz.iter().map(|&p| t.forward(p)).collect();
        let inside = joints.iter().filter(|c| crop.pixel_at(c[0], c[1]).is_some()).count();
        println!("{inside} of {} joints inside the crop; surface in front of each joint (mm):", joints.len());
        for (j, c) in joints.iter().enumerate() {
            let gap = crop
                .pixel_at(c[0], c[1])
                .filter(|&p| crop.hand_mask()[p])
                .map(|p| c[2] - crop.depth()[p] as f64);
            let name = eval_joints[j].name;
            match gap {
                Some(g) => println!("  {name:>14}: {g:6.1}"),
                None => println!("  {name:>14}: off the hand"),
            }
        }
        let text = format!("{} line {line}, cube {} mm", dataset.name(), spec.cube_mm);
        img = crop_with_skeleton(&crop, &xyz, dataset.eval_layout(), 3, &text);
    }
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    }
    write_atomic(&args.out, &png_bytes(&img))
        .with_context(|| format!("{}: cannot write", args.out.display()))?;
    println!("wrote {}", args.out.display());
    Ok(())
}
