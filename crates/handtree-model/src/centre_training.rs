//! Stage 1 of `handtree train`: the centre network is trained on coarse crops around the
//! depth-only estimate of the run's first training frames, then frozen; on the frames after
//! those (which it never trained on) the error of the test-time centre is measured. Those
//! offsets are the jitter of the pose network's training crops (stage 2), so the pose network
//! trains on the centre error it will meet at test time.

use std::time::Instant;

use handtree_core::{CentreParams, Crop, CropTransform, DepthImage, estimate_centre};
use handtree_data::{CentreErrorStats, LabelledFrames};
use rayon::prelude::*;
use tch::Device;

use crate::centre_net::{CentreConfig, CentreNet, CentreTrainingSet};
use crate::error::TrainError;
use crate::run_dir::CentreReport;

/// Frames refined per network call during calibration.
const CHUNK: usize = 128;

/// Trains the centre network (when `config.refine`) and measures the test-time centre's error.
pub fn train_centre_net(
    frames: &dyn LabelledFrames,
    config: &CentreConfig,
    seed: u64,
    device: Device,
) -> Result<(Option<CentreNet>, CentreReport), TrainError> {
    let t0 = Instant::now();
    let params = CentreParams::default();
    let camera = frames.camera();
    let layout = frames.layout().hand();
    let (train_frames, calibration_frames) = split_frames(frames.len(), config);
    let spec = config.crop_spec();
    let net = if config.refine {
        // Coarse crops of the first training frames, in parallel, one reader per job.
        let items: Vec<Option<(Crop, [f64; 3], [f64; 3])>> = (0..train_frames as u64)
            .into_par_iter()
            .map_init(
                || frames.reader(),
                |reader, i| -> Result<_, TrainError> {
                    let f = reader.read(i)?;
                    // A frame where no hand is found teaches nothing about refining: skipped.
                    let Ok(coarse) = estimate_centre(f.depth, &camera, &params) else { return Ok(None) };
                    let t = CropTransform::new(camera, coarse, spec).expect("an estimate has depth");
                    Ok(Some((Crop::new(f.depth, t), coarse, layout.palm_centre(f.joints))))
                },
            )
            .collect::<Result<_, _>>()?;
        let mut set = CentreTrainingSet::default();
        for (crop, coarse, palm) in items.iter().flatten() {
            set.push(crop, *coarse, *palm);
        }
        if set.is_empty() {
            return Err(TrainError::Run(format!(
                "centre network: no hand found in any of the first {} training frames",
                train_frames
            )));
        }
        tch::manual_seed(crate::model::step_seed(seed, usize::MAX - 1) ^ 0xCE47);
        let mut net = CentreNet::new(config, device);
        net.train(&set, seed)?;
        Some(net)
    } else {
        None
    };
    // Calibration: the frames after the training ones.
    let first = train_frames as u64;
    let (mut estimate_off, mut final_off) = (Vec::new(), Vec::new());
    for start in (0..calibration_frames as u64).step_by(CHUNK) {
        let end = (start + CHUNK as u64).min(calibration_frames as u64);
        let read: Vec<Option<(DepthImage, [f64; 3], [f64; 3])>> = (first + start..first + end)
            .into_par_iter()
            .map_init(
                || frames.reader(),
                |reader, i| -> Result<_, TrainError> {
                    let f = reader.read(i)?;
                    Ok(estimate_centre(f.depth, &camera, &params)
                        .ok()
                        .map(|c| (f.depth.clone(), c, layout.palm_centre(f.joints))))
                },
            )
            .collect::<Result<_, _>>()?;
        let read: Vec<_> = read.into_iter().flatten().collect();
        let refined = match &net {
            Some(net) => net.refine(&read.iter().map(|(d, c, _)| (d, *c)).collect::<Vec<_>>(), &camera),
            None => read.iter().map(|(_, c, _)| *c).collect(),
        };
        for ((_, coarse, palm), r) in read.iter().zip(refined) {
            estimate_off.push(sub(*coarse, *palm));
            final_off.push(sub(r, *palm));
        }
    }
    let report = CentreReport {
        key: String::new(),
        seconds: t0.elapsed().as_secs_f64(),
        refined: net.is_some(),
        estimate_error: CentreErrorStats::of(&estimate_off),
        calibration_error: CentreErrorStats::of(&final_off),
        held_out_error: None,
        residuals_mm: final_off,
    };
    Ok((net, report))
}

/// The (training, calibration) frame counts: the configured ones, unless a finite set is too
/// small for both, whose last fifth (at most the configured calibration frames) is then kept
/// for calibration, so that the measured error is never that of frames the network trained on.
fn split_frames(len: Option<usize>, config: &CentreConfig) -> (usize, usize) {
    match len {
        Some(n) if n < config.train_frames + config.calibration_frames => {
            let calibration = (n / 5).clamp(1, config.calibration_frames.max(1)).min(n.saturating_sub(1));
            (n - calibration, calibration)
        }
        _ => (config.train_frames, config.calibration_frames),
    }
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn calibration_frames_are_never_training_frames() {
        let c = CentreConfig::default();
        assert_eq!(split_frames(None, &c), (4096, 1024));
        assert_eq!(split_frames(Some(100_000), &c), (4096, 1024));
        assert_eq!(split_frames(Some(2000), &c), (1600, 400));
        assert_eq!(split_frames(Some(4500), &c), (3600, 900));
        let (t, k) = split_frames(Some(3), &c);
        assert!(t + k <= 3 && k >= 1 && t >= 1);
    }
}
