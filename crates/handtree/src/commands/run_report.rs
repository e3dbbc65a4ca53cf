//! The report of a trained run, for a person to look at: the field's scores of the model on its
//! held-out set (table, JSON, success-rate and per-joint charts), the training curve, a sheet of
//! held-out crops with the true (solid) and predicted (hollow) skeletons, and the predictions and
//! ground truth in the field's uvd format.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use handtree_core::{Dataset, JOINT_COUNT, write_atomic};
use handtree_eval::overlay::{
    Skeleton2d, Style, caption, contact_sheet, crop_picture, draw_skeleton, png_bytes,
};
use handtree_eval::plot::line_chart;
use handtree_eval::{Evaluation, JointErrors, MethodScore, PoseTable, default_thresholds};
use handtree_model::Device;
use handtree_model::train::{Model, RunDir, held_out};

/// What the report found.
pub struct RunReport {
    /// The evaluation (all numbers).
    pub evaluation: Evaluation,
    /// The report folder.
    pub dir: PathBuf,
}

/// Scores the run in `run_dir` on `frames` held-out samples and writes `run_dir/report/`.
pub fn write_run_report(run_dir: &Path, device: Device, frames: usize) -> Result<RunReport> {
    if frames == 0 {
        anyhow::bail!("--frames must be at least 1 (held-out frames to score)");
    }
    let run = RunDir::new(run_dir);
    let model =
        Model::load(&run, device).with_context(|| format!("{}: cannot load the run", run_dir.display()))?;
    let val = held_out(&model.config, &model.template, frames)?;
    let scores = model.score(&val);
    let dataset = Dataset::Synth;
    let errors = JointErrors::from_mm(JOINT_COUNT, scores.errors_mm.clone());
    let name = model.config.name.clone();
    let method = MethodScore::from_errors(&name, run_dir, &errors, &default_thresholds());
    let gt_label = run_dir.join("report/labels_uvd.txt");
    let evaluation = Evaluation::from_scores(dataset, &gt_label, vec![method]);
    let dir = run_dir.join("report");
    evaluation.write_report(&dir)?;

    // Predictions and ground truth in the field's format.
    let (mut pred_uvd, mut gt_uvd) = (Vec::new(), Vec::new());
    let mut k = 0;
    for b in &val.batches {
        for i in 0..b.size {
            let gt = b.sample_joints(i);
            for j in 0..JOINT_COUNT {
                pred_uvd.push(b.uvd(i, scores.predicted[k]));
                gt_uvd.push(b.uvd(i, [gt[3 * j] as f64, gt[3 * j + 1] as f64, gt[3 * j + 2] as f64]));
                k += 1;
            }
        }
    }
    PoseTable::new(JOINT_COUNT, pred_uvd).write(&dir.join("predictions_uvd.txt"))?;
    PoseTable::new(JOINT_COUNT, gt_uvd).write(&gt_label)?;

    // The training curve.
    let points: Vec<(f64, f64)> =
        run.metrics_points().iter().filter_map(|p| Some((p.seconds / 60.0, p.val_mean_mm?))).collect();
    if !points.is_empty() {
        let png = line_chart(
            &format!("{name}: held-out mean error"),
            "Training time (minutes)",
            "Mean 3D error (mm)",
            &[(&name, &points)],
        )?;
        write_atomic(&dir.join("training_curve.png"), &png)?;
    }

    // Held-out crops with both skeletons.
    let fingers: Vec<_> = dataset.eval_joints().iter().map(|j| j.finger).collect();
    let mut tiles = Vec::new();
    let (mut k, scale) = (0usize, 2.0);
    'outer: for b in &val.batches {
        let s = b.input_size;
        let s2 = s * s;
        for i in 0..b.size {
            if tiles.len() == 24 {
                break 'outer;
            }
            let input = &b.input[i * s2..(i + 1) * s2];
            let depth: Vec<f32> = input.iter().map(|x| x * b.half_cube).collect();
            let hand: Vec<bool> = depth.iter().map(|d| d.abs() <= b.half_cube).collect();
            let mut img = crop_picture(&depth, &hand, s, b.half_cube, scale as u32);
            let gt = b.sample_joints(i);
            let gt_pts: Vec<[f64; 2]> = (0..JOINT_COUNT)
                .map(|j| b.crop_uv(i, [gt[3 * j] as f64, gt[3 * j + 1] as f64, gt[3 * j + 2] as f64]))
                .collect();
            let pred_pts: Vec<[f64; 2]> =
                (0..JOINT_COUNT).map(|j| b.crop_uv(i, scores.predicted[k + j])).collect();
            let err: f64 = scores.errors_mm[k..k + JOINT_COUNT].iter().sum::<f64>() / JOINT_COUNT as f64;
            draw_skeleton(
                &mut img,
                &Skeleton2d { points: &gt_pts, bones: dataset.eval_bones(), fingers: &fingers },
                scale,
                Style::Solid,
            );
            draw_skeleton(
                &mut img,
                &Skeleton2d { points: &pred_pts, bones: dataset.eval_bones(), fingers: &fingers },
                scale,
                Style::Hollow,
            );
            caption(&mut img, &format!("{err:.1} mm"));
            tiles.push(img);
            k += JOINT_COUNT;
        }
    }
    write_atomic(&dir.join("predictions.png"), &png_bytes(&contact_sheet(&tiles, 6)))?;
    Ok(RunReport { evaluation, dir })
}
