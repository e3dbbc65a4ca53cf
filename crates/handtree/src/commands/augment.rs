//! `handtree augment`: a grid of original crops and their augmentations, skeletons drawn, to
//! look at (unrealistic warps are defects).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use handtree_core::{
    Crop, CropSpec, CropTransform, JOINT_COUNT, JointLayout, Rng, palm_centre, write_atomic,
};
use handtree_data::augment::{AugmentConfig, AugmentMode, augment};
use handtree_data::{FrameSource, NyuDir, SynthConfig, Synthesizer};
use handtree_eval::overlay::{contact_sheet, crop_with_skeleton, png_bytes};

/// Arguments of `handtree augment`.
#[derive(Args, Debug)]
pub struct AugmentArgs {
    /// An NYU-format folder (joint_data.mat + depth PNGs, 36 or 21 joints); default: synthetic hands.
    #[arg(long)]
    input: Option<PathBuf>,
    /// Originals (rows).
    #[arg(long, default_value_t = 6)]
    count: usize,
    /// Augmentations per original (columns after the original).
    #[arg(long, default_value_t = 5)]
    per: usize,
    /// `non-rigid` (the paper's) or `standard` (scale and rotation).
    #[arg(long, default_value = "non-rigid", value_parser = ["non-rigid", "standard"])]
    mode: String,
    /// In-plane rotation range (degrees, ±).
    #[arg(long, default_value_t = 30.0)]
    rotation: f64,
    /// Seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// The grid picture.
    #[arg(long, default_value = "out/augment.png")]
    out: PathBuf,
}

/// One original sample: crop and canonical joints.
fn originals(args: &AugmentArgs, spec: CropSpec) -> Result<Vec<(Crop, [[f64; 3]; JOINT_COUNT])>> {
    let mut out = Vec::with_capacity(args.count);
    match &args.input {
        None => {
            let mut s = Synthesizer::new(SynthConfig::default());
            for i in 0..args.count {
                let g = s.generate(args.seed, i as u64);
                let t = CropTransform::new(s.config().camera, palm_centre(&g.joints), spec)?;
                out.push((Crop::new(s.depth(), t), g.joints));
            }
        }
        Some(dir) => {
            let set = NyuDir::open(dir, 0)?;
            let layout = set.layout().hand();
            for i in 0..args.count.min(set.len()) {
                let frame = set.load(i)?;
                let joints = layout.canonical_hand(&frame.joints).with_context(|| {
                    format!("{}: its {} joints do not cover the canonical hand", dir.display(), layout.layout)
                })?;
                let t = CropTransform::new(frame.camera, palm_centre(&joints), spec)?;
                out.push((Crop::new(&frame.depth, t), joints));
            }
        }
    }
    Ok(out)
}

/// Runs `handtree augment`.
pub fn run(args: AugmentArgs) -> Result<()> {
    let spec = CropSpec { cube_mm: 300.0, size: 128 };
    let mode = if args.mode == "standard" { AugmentMode::Standard } else { AugmentMode::NonRigid };
    let config = AugmentConfig { mode, rotation_deg: args.rotation, ..AugmentConfig::default() };
    let tile = |crop: &Crop, joints: &[[f64; 3]; JOINT_COUNT], text: &str| {
        crop_with_skeleton(crop, joints, JointLayout::Canonical21, 2, text)
    };
    let mut tiles = Vec::new();
    for (i, (crop, joints)) in originals(&args, spec)?.into_iter().enumerate() {
        tiles.push(tile(&crop, &joints, &format!("#{i} original")));
        for k in 0..args.per {
            let (mut c, mut j) = (crop.clone(), joints);
            let mut rng = Rng::stream(args.seed ^ 0xA06, (i * args.per + k) as u64);
            let d = augment(&config, &mut c, JointLayout::Canonical21.hand(), &mut j, &mut rng);
            let palm: String = ["x", "y"]
                .iter()
                .zip(d.palm)
                .filter(|(_, f)| *f != 1.0)
                .map(|(axis, f)| format!(" palm {axis} x{f:.2}"))
                .collect();
            tiles.push(tile(&c, &j, &format!("{:+.0}deg{palm}", d.rotation.to_degrees())));
        }
    }
    if tiles.is_empty() {
        bail!("no samples to augment");
    }
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    }
    write_atomic(&args.out, &png_bytes(&contact_sheet(&tiles, args.per + 1)))?;
    println!(
        "wrote {} ({} originals x {} augmentations, {:?})",
        args.out.display(),
        tiles.len() / (args.per + 1),
        args.per,
        mode
    );
    Ok(())
}
