//! `handtree dedup`: the paper's redundancy removal over a label file: how many frames remain
//! when frames within `threshold` mm (largest joint distance) of a kept frame are dropped.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Result, bail};
use clap::Args;
use handtree_core::{Dataset, remove_redundant, write_atomic};
use handtree_data::NyuLabels;
use handtree_eval::PoseTable;

/// Arguments of `handtree dedup`.
#[derive(Args, Debug)]
pub struct DedupArgs {
    /// Labels: the field's uvd text format (with --dataset's camera and joints), or an NYU
    /// `joint_data.mat` (xyz, every kinect's frames, as the paper counts them).
    #[arg(long)]
    labels: PathBuf,
    /// Camera and joint layout of a uvd label file.
    #[arg(long, default_value = "nyu")]
    dataset: Dataset,
    /// Frames closer than this (mm, largest joint distance) to a kept frame are redundant.
    #[arg(long, default_value_t = 10.0)]
    threshold: f64,
    /// Write the kept frames' 1-based line (frame) numbers here, one per line.
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Runs `handtree dedup`.
pub fn run(args: DedupArgs) -> Result<()> {
    if args.threshold.is_nan() || args.threshold <= 0.0 {
        bail!("--threshold must be positive");
    }
    let is_mat = args.labels.extension().is_some_and(|e| e == "mat");
    let (poses, joints): (Vec<[f64; 3]>, usize) = if is_mat {
        let l = NyuLabels::read(&args.labels)?;
        let all = (0..l.kinects()).flat_map(|k| (0..l.frames()).map(move |f| (k, f)));
        (all.flat_map(|(k, f)| l.xyz(k, f).to_vec()).collect(), l.joints())
    } else {
        let joints = args.dataset.eval_joints().len();
        let t = PoseTable::read(&args.labels, joints)?;
        let cam = args.dataset.eval_camera();
        (t.uvd().iter().map(|&p| cam.uvd_to_xyz(p)).collect(), joints)
    };
    let frames = poses.len() / joints;
    let start = Instant::now();
    let kept = remove_redundant(&poses, joints, args.threshold);
    let secs = start.elapsed().as_secs_f64();
    println!(
        "{} of {frames} frames remain ({:.1} %) at {} mm; {joints} joints; {secs:.2} s",
        kept.len(),
        100.0 * kept.len() as f64 / frames.max(1) as f64,
        args.threshold
    );
    if let Some(out) = &args.out {
        let mut text = String::with_capacity(kept.len() * 7);
        for k in &kept {
            let _ = writeln!(text, "{}", k + 1);
        }
        write_atomic(out, text.as_bytes())?;
    }
    Ok(())
}
