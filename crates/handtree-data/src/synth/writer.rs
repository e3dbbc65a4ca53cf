//! Synthetic hands on disk, in NYU's format (`depth_1_<n>.png` + `joint_data.mat` with the 21
//! canonical joints), so that the NYU reader and every tool downstream read them unchanged; or
//! as a depth camera's software exports its frames (16-bit PNGs in the sensor's raw unit, with
//! a camera file), to try the path a user's own recordings take.
//! Frames are rendered and encoded in parallel; each file is written atomically.

use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use handtree_core::{DepthImage, JOINT_COUNT};
use rayon::prelude::*;

use super::{SynthConfig, SynthSample, Synthesizer};
use crate::error::DataError;
use crate::nyu::{self, NyuLabels};

/// What a written split holds.
#[derive(Debug, Clone)]
pub struct SplitSummary {
    /// Per frame, the ground truth.
    pub samples: Vec<SynthSample>,
    /// Fraction of joints that are self-occluded (not visible) over the split.
    pub occluded_fraction: f64,
}

/// Renders frames `0..count` of stream `seed` into `dir` (created if needed) as NYU files:
/// `depth_1_<n>.png` and `joint_data.mat`. `progress` is called with the number of frames done.
pub fn write_split(
    dir: &Path,
    config: &SynthConfig,
    seed: u64,
    count: usize,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<SplitSummary, DataError> {
    let summary = render_split(dir, config, seed, count, progress, &|i, depth| {
        nyu::write_depth(&dir.join(nyu::depth_file_name(0, i)), depth)
    })?;
    let uvd = summary.samples.iter().flat_map(|s| s.uvd).collect();
    let xyz = summary.samples.iter().flat_map(|s| s.joints).collect();
    NyuLabels::new(1, count, JOINT_COUNT, uvd, xyz).write(&dir.join("joint_data.mat"), true)?;
    Ok(summary)
}

/// The file name of frame `i` of a camera-format split (`depth_000000.png`, ...).
pub fn camera_file_name(i: usize) -> String {
    format!("depth_{i:06}.png")
}

/// Renders frames `0..count` of stream `seed` into `dir` as a camera's files: 16-bit grey PNGs
/// `depth_<n>.png` in raw units of `unit_mm` millimetres (no labels; the caller writes them).
pub fn write_camera_split(
    dir: &Path,
    config: &SynthConfig,
    unit_mm: f64,
    seed: u64,
    count: usize,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<SplitSummary, DataError> {
    render_split(dir, config, seed, count, progress, &|i, depth| {
        crate::png_depth::write_raw_depth_png(&dir.join(camera_file_name(i)), depth, unit_mm)
    })
}

/// Renders frames `0..count` of stream `seed` into `dir` (created if needed), `write` storing
/// frame `i`'s depth.
fn render_split(
    dir: &Path,
    config: &SynthConfig,
    seed: u64,
    count: usize,
    progress: &(dyn Fn(usize) + Sync),
    write: &(dyn Fn(usize, &DepthImage) -> Result<(), DataError> + Sync),
) -> Result<SplitSummary, DataError> {
    std::fs::create_dir_all(dir).map_err(|e| DataError::io(dir, e))?;
    let samples = render_frames(config, seed, count, progress, write)?;
    let hidden = samples.iter().flat_map(|s| s.visible).filter(|v| !v).count();
    let occluded_fraction = hidden as f64 / (count * JOINT_COUNT).max(1) as f64;
    Ok(SplitSummary { samples, occluded_fraction })
}

/// Renders frames `0..count` of stream `seed` in parallel (a synthesizer per thread), `write`
/// storing frame `i`'s depth; `progress` is called with the number of frames done. The samples
/// come back in order.
pub(crate) fn render_frames(
    config: &SynthConfig,
    seed: u64,
    count: usize,
    progress: &(dyn Fn(usize) + Sync),
    write: &(dyn Fn(usize, &DepthImage) -> Result<(), DataError> + Sync),
) -> Result<Vec<SynthSample>, DataError> {
    let done = AtomicUsize::new(0);
    (0..count)
        .into_par_iter()
        .map_init(
            || Synthesizer::new(config.clone()),
            |synth, i| {
                let sample = synth.generate(seed, i as u64);
                write(i, synth.depth())?;
                progress(done.fetch_add(1, Ordering::Relaxed) + 1);
                Ok(sample)
            },
        )
        .collect()
}
