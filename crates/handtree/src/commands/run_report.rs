//! The report of a trained run, for a person to look at: the field's scores of the model on its
//! held-out set (table, JSON, success-rate and per-joint charts), the training curve, a sheet of
//! held-out crops with the true (solid) and predicted (hollow) skeletons, and the predictions and
//! ground truth in the field's uvd format.

use std::path::{Path, PathBuf};

use anyhow::Result;
use handtree_core::write_atomic;
use handtree_data::{CentreErrorStats, CentreStrategy};
use handtree_eval::overlay::{
    Skeleton2d, Style, caption, contact_sheet, crop_picture, draw_skeleton, png_bytes,
};
use handtree_eval::plot::line_chart;
use handtree_eval::{Evaluation, MethodScore, PoseTable, RealScore, default_thresholds};
use handtree_model::held_out::{held_out, score_as_predicted};
use handtree_model::inference::Predictor;
use handtree_model::model::Engine;
use handtree_model::run_dir::RunDir;
use handtree_model::sources::RunFrames;

use crate::commands::centres::{CentreArgs, Centres};
use crate::commands::device::DeviceArg;
use crate::commands::real::score_real_frames;

/// What the report found.
pub struct RunReport {
    /// The evaluation (all numbers).
    pub evaluation: Evaluation,
    /// The report folder.
    pub dir: PathBuf,
    /// How far the centres used lie from the labels' palm centres.
    pub centre_error: Option<CentreErrorStats>,
    /// How the centres were found.
    pub strategy: CentreStrategy,
    /// With the int8 engine: the fp32 network's mean error on the same frames (mm).
    pub fp32_mean_mm: Option<f64>,
    /// The run on the shipped real NYU frames (user's path), where the data is found.
    pub real: Option<RealScore>,
}

/// The report folder of a run scored with `strategy`: `report/` on the user's path,
/// `report-ground-truth-centres/` for the diagnostic, so that neither overwrites the other.
pub fn report_dir(run_dir: &Path, strategy: CentreStrategy) -> PathBuf {
    match strategy {
        CentreStrategy::GroundTruth => run_dir.join("report-ground-truth-centres"),
        _ => run_dir.join("report"),
    }
}

/// Scores the run in `run_dir` on `frames` held-out frames, centred as `centres` says (the
/// run's own test-time centres for `depth`; a centres file's, one line per held-out frame and in
/// the held-out frames' camera, for `file`), and writes the report folder ([`report_dir`]).
pub fn write_run_report(
    run_dir: &Path,
    device: &DeviceArg,
    frames: usize,
    centres: &CentreArgs,
    out: Option<&Path>,
) -> Result<RunReport> {
    if frames == 0 {
        anyhow::bail!("--frames must be at least 1 (held-out frames to score)");
    }
    let run = RunDir::new(run_dir);
    let mut model = device.load(run_dir)?;
    let camera = RunFrames::open(&model.config)?.held_out.camera();
    let Centres { strategy, given } = centres.resolve(&camera, Some(frames))?;
    let localiser = model.localiser_for(strategy, given)?;
    let val = held_out(&model, frames, &localiser)?;
    let refined = strategy == CentreStrategy::Depth && localiser.refines();
    let scores = score_as_predicted(&model, &val)?;
    // int8 is scored beside fp32 on the same frames, so that its cost is visible.
    let int8 = model.engine() == Engine::OnnxRuntimeInt8;
    let fp32_mean_mm = if int8 {
        model.use_engine(Engine::Auto, &run)?;
        Some(score_as_predicted(&model, &val)?.mean_mm)
    } else {
        None
    };
    let layout = model.config.model.joints;
    let hand = layout.hand();
    let data = match &model.config.data {
        handtree_model::config::DataConfig::Synth { .. } => "synth".to_string(),
        handtree_model::config::DataConfig::Dataset { dataset, .. } => dataset.name().to_string(),
    };
    let name =
        format!("{}{}{}", model.config.name, if int8 { " [int8]" } else { "" }, strategy.diagnostic_label());
    let method = MethodScore::from_errors(&name, run_dir, &scores.errors, &default_thresholds());
    let dir = out.map_or_else(|| report_dir(run_dir, strategy), Path::to_path_buf);
    let gt_label = dir.join("labels_uvd.txt");
    let evaluation = Evaluation::from_scores(&data, layout, &gt_label, vec![method]);
    evaluation.write_report(&dir)?;

    // Predictions and ground truth in the field's format (uvd through the frames' camera).
    let uvd = |joints: &[Vec<[f64; 3]>]| -> Vec<[f64; 3]> {
        joints.iter().flatten().map(|&p| camera.xyz_to_uvd(p)).collect()
    };
    PoseTable::new(hand.len(), uvd(&scores.predicted)).write(&dir.join("predictions_uvd.txt"))?;
    PoseTable::new(hand.len(), uvd(&val.truth)).write(&gt_label)?;

    // The training curve.
    let points: Vec<(f64, f64)> =
        run.metrics_points().iter().filter_map(|p| Some((p.seconds / 60.0, p.val_mean_mm?))).collect();
    if !points.is_empty() {
        let png = line_chart(
            &format!("{}: held-out mean error (depth-only centres)", model.config.name),
            "Training time (minutes)",
            "Mean 3D error (mm)",
            &[(&model.config.name, &points)],
        )?;
        write_atomic(&dir.join("training_curve.png"), &png)?;
    }

    // Held-out crops with both skeletons, through each crop's own transform.
    let fingers: Vec<_> = (0..hand.len()).map(|j| hand.finger_of(j)).collect();
    let bones = hand.bones();
    let scale = 2.0;
    let mut tiles = Vec::new();
    for (i, crop) in val.pictures.iter().enumerate() {
        let t = crop.transform();
        let half = (t.spec().cube_mm / 2.0) as f32;
        let mut img = crop_picture(crop.depth(), crop.hand_mask(), crop.size(), half, scale as u32);
        let project = |joints: &[[f64; 3]]| -> Vec<[f64; 2]> {
            joints
                .iter()
                .map(|&p| {
                    let c = t.forward(p);
                    [c[0], c[1]]
                })
                .collect()
        };
        let (gt_pts, pred_pts) = (project(&val.truth[i]), project(&scores.predicted[i]));
        draw_skeleton(
            &mut img,
            &Skeleton2d { points: &gt_pts, bones: &bones, fingers: &fingers },
            scale,
            Style::Solid,
        );
        draw_skeleton(
            &mut img,
            &Skeleton2d { points: &pred_pts, bones: &bones, fingers: &fingers },
            scale,
            Style::Hollow,
        );
        let err: f64 = scores.errors.frame(i).iter().sum::<f64>() / hand.len() as f64;
        caption(&mut img, &format!("{err:.1} mm"));
        tiles.push(img);
    }
    write_atomic(&dir.join("predictions.png"), &png_bytes(&contact_sheet(&tiles, 6)))?;
    let centre_error = val.centre_error();
    if let Some(c) = &centre_error {
        let text = serde_json::to_string_pretty(&serde_json::json!({
            "centres": strategy.name(),
            "refined": refined,
            "centre_error": c,
        }))?;
        write_atomic(&dir.join("centres.json"), text.as_bytes())?;
    }
    // The real frames, on the user's path whatever `centres` said (they have no centres file).
    if int8 {
        model.use_engine(Engine::OnnxRuntimeInt8, &run)?;
    }
    let real = score_real_frames(&Predictor::from_model(model), &dir)?;
    Ok(RunReport { evaluation, dir, centre_error, strategy, fp32_mean_mm, real })
}
