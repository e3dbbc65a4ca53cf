//! Stage 1 of `handtree train`: the centre network is trained on coarse crops around the
//! depth-only estimate of the run's first training frames, then frozen; on the frames after
//! those (which it never trained on) the error of the test-time centre is measured. Those
//! offsets are the jitter of the pose network's training crops (stage 2), so the pose network
//! trains on the centre error it will meet at test time. Both passes of the centre network
//! (coarse, fine) train on crops cut in one read of the training frames.

use std::time::Instant;

use handtree_core::{
    Candidates, CentreParams, CentreScratch, Crop, CropTransform, DepthImage, Rng, hand_candidates_with,
};
use handtree_data::{CentreErrorStats, LabelledFrames};
use rayon::prelude::*;
use tch::Device;

use crate::centre_net::{CentreConfig, CentreInt8, CentreNet, CentreTrainingSet};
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
    let camera = frames.camera();
    let (train_frames, calibration_frames) = split_frames(frames.len(), config);
    let spec = config.crop_spec();
    let net = if config.refine {
        // Crops of the first training frames, in parallel, one reader per job: the coarse crop
        // around the depth-only estimate and, for the fine pass, a crop around the palm centre
        // moved by a Gaussian offset drawn per frame.
        let fine_spec = config.fine_spec();
        let (jitter_mm, per_frame) =
            config.fine.as_ref().map_or((0.0, 0), |f| (f.jitter_mm, f.crops_per_frame));
        // Coarse crops: around the rules' choice, or, for a scored pass, around each of the
        // frame's first candidates.
        type Item = (Vec<(Crop, [f64; 3])>, [f64; 3], Vec<(Crop, [f64; 3])>);
        let most = config.candidates();
        // A frame where no hand is found teaches nothing about refining: skipped.
        let items: Vec<Item> =
            map_candidates(frames, 0..train_frames as u64, most, |i, depth, candidates, palm| {
                let coarse = candidates
                    .iter()
                    .map(|&c| {
                        let t = CropTransform::new(camera, c, spec).expect("an estimate has depth");
                        (Crop::new(depth, t), c)
                    })
                    .collect();
                let mut rng = Rng::stream(seed ^ 0xF1AE_CE47, i);
                let fine = fine_spec.map_or_else(Vec::new, |fine_spec| {
                    (0..per_frame)
                        .filter_map(|_| {
                            let at: [f64; 3] = std::array::from_fn(|k| palm[k] + jitter_mm * rng.normal());
                            let t = CropTransform::new(camera, at, fine_spec).ok()?;
                            Some((Crop::new(depth, t), at))
                        })
                        .collect()
                });
                (coarse, palm, fine)
            })?;
        let (mut coarse_set, mut fine_set) = (CentreTrainingSet::default(), CentreTrainingSet::default());
        for (coarse, palm, fine) in &items {
            for (crop, at) in coarse {
                match &config.score {
                    Some(score) => coarse_set.push_candidate(crop, *at, *palm, score),
                    None => coarse_set.push(crop, *at, *palm),
                }
            }
            for (crop, at) in fine {
                fine_set.push(crop, *at, *palm);
            }
        }
        if coarse_set.is_empty() {
            return Err(TrainError::Run(format!(
                "centre network: no hand found in any of the first {} training frames",
                train_frames
            )));
        }
        tch::manual_seed(crate::model::step_seed(seed, usize::MAX - 1) ^ 0xCE47);
        let mut net = CentreNet::new(config, device);
        // The budget covers the whole stage: what reading took is spent, calibration (a small
        // share, at inference speed) is left a tenth.
        let deadline = (config.max_seconds > 0.0)
            .then(|| t0 + std::time::Duration::from_secs_f64(0.9 * config.max_seconds));
        net.train(&coarse_set, &fine_set, seed, deadline)?;
        Some(net)
    } else {
        None
    };
    // Calibration: the frames after the training ones.
    let first = train_frames as u64;
    let (mut estimate_off, mut chosen_off, mut coarse_off, mut final_off) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let most = config.candidates();
    for start in (0..calibration_frames as u64).step_by(CHUNK) {
        let end = (start + CHUNK as u64).min(calibration_frames as u64);
        let read = read_candidates(frames, first + start..first + end, most)?;
        let chosen: Vec<[f64; 3]> = match &net {
            Some(net) => {
                let frames: Vec<_> = read.iter().map(|(d, c, _)| (d, &c[..])).collect();
                net.choose(&frames, &camera).into_iter().zip(&read).map(|(k, (_, c, _))| c[k]).collect()
            }
            None => read.iter().map(|(_, c, _)| c[0]).collect(),
        };
        let passes = match &net {
            Some(net) => {
                let pairs: Vec<_> = read.iter().zip(&chosen).map(|((d, _, _), c)| (d, *c)).collect();
                net.refine_each_pass(&pairs, &camera, config.fine_passes())
            }
            None => vec![chosen.clone()],
        };
        let last = passes.len() - 1;
        for (k, (_, candidates, palm)) in read.iter().enumerate() {
            estimate_off.push(sub(candidates[0], *palm));
            if net.as_ref().is_some_and(|n| n.scores()) {
                chosen_off.push(sub(chosen[k], *palm));
            }
            if last > 0 {
                coarse_off.push(sub(passes[0][k], *palm));
            }
            final_off.push(sub(passes[last][k], *palm));
        }
    }
    let report = CentreReport {
        key: String::new(),
        seconds: t0.elapsed().as_secs_f64(),
        refined: net.is_some(),
        estimate_error: CentreErrorStats::of(&estimate_off),
        chosen_error: CentreErrorStats::of(&chosen_off),
        coarse_error: CentreErrorStats::of(&coarse_off),
        calibration_error: CentreErrorStats::of(&final_off),
        held_out_error: None,
        residuals_mm: final_off,
    };
    Ok((net, report))
}

/// A frame's depth, its candidate centres (the blob rules' choice first) and its palm centre
/// (camera mm).
type FrameCandidates = (DepthImage, Vec<[f64; 3]>, [f64; 3]);

/// Each of frames `range` (in parallel) where a hand is found, with at most `most` candidates.
fn read_candidates(
    frames: &dyn LabelledFrames,
    range: std::ops::Range<u64>,
    most: Candidates,
) -> Result<Vec<FrameCandidates>, TrainError> {
    map_candidates(frames, range, most, |_, depth, candidates, palm| (depth.clone(), candidates, palm))
}

/// `per_frame(index, depth, candidates, palm centre)` of each of frames `range` (in parallel, a
/// reader per job) where the depth-only estimate finds a hand (at most `most` candidates, camera
/// mm; the labels' palm centre), in order; frames without one are left out.
fn map_candidates<T: Send>(
    frames: &dyn LabelledFrames,
    range: std::ops::Range<u64>,
    most: Candidates,
    per_frame: impl Fn(u64, &DepthImage, Vec<[f64; 3]>, [f64; 3]) -> T + Sync,
) -> Result<Vec<T>, TrainError> {
    let (camera, layout, params) = (frames.camera(), frames.layout().hand(), CentreParams::default());
    let mapped: Vec<Option<T>> = range
        .into_par_iter()
        .map_init(
            || (frames.reader(), CentreScratch::default()),
            |(reader, scratch), i| -> Result<_, TrainError> {
                let f = reader.read(i)?;
                let candidates = hand_candidates_with(f.depth, &camera, &params, scratch, most);
                Ok((!candidates.is_empty())
                    .then(|| per_frame(i, f.depth, candidates, layout.palm_centre(f.joints))))
            },
        )
        .collect::<Result<_, _>>()?;
    Ok(mapped.into_iter().flatten().collect())
}

/// Frames the centre network's int8 graphs are calibrated on.
pub const INT8_CALIBRATION_FRAMES: usize = 256;

/// The int8 graphs of `net` ([`CentreNet::quantise`]), calibrated on the first
/// [`INT8_CALIBRATION_FRAMES`] of stage 1's calibration frames of `frames` (the run's training
/// frames after those the network trained on), from their depth-only candidates as at test time.
pub fn quantise_centre_net(
    net: &CentreNet,
    frames: &dyn LabelledFrames,
    config: &CentreConfig,
) -> Result<CentreInt8, TrainError> {
    let (first, calibration) = split_frames(frames.len(), config);
    let n = calibration.clamp(1, INT8_CALIBRATION_FRAMES);
    let read = read_candidates(frames, first as u64..(first + n) as u64, config.candidates())?;
    let pairs: Vec<(&DepthImage, &[[f64; 3]])> = read.iter().map(|(d, c, _)| (d, &c[..])).collect();
    net.quantise(&pairs, &frames.camera()).map_err(|e| TrainError::Run(format!("centre network int8: {e}")))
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
