//! Synthetic hands on disk, in NYU's format (`depth_1_<n>.png` + `joint_data.mat` with the 21
//! canonical joints), so that the NYU reader and every tool downstream read them unchanged; or
//! as a depth camera's software exports its frames (16-bit PNGs in the sensor's raw unit, with
//! a camera file), to try the path a user's own recordings take.
//! Frames are rendered and encoded in parallel; their files are written atomically, in batches
//! made durable together ([`AtomicBatch`]).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use handtree_core::{AtomicBatch, DepthImage, JOINT_COUNT};
use rayon::prelude::*;

use super::{SynthConfig, SynthSample, Synthesizer};
use crate::error::DataError;
use crate::nyu::{self, NyuLabels};
use crate::png_depth::DepthPng;

/// A frame's file as a writer encodes it: its bytes and where they go.
pub(crate) type EncodeFrame<'a> =
    dyn Fn(usize, &DepthImage) -> Result<(Vec<u8>, PathBuf), DataError> + Sync + 'a;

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
        let path = dir.join(nyu::depth_file_name(0, i));
        Ok((nyu::depth_bytes(&path, depth)?, path))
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
        let path = dir.join(camera_file_name(i));
        Ok((crate::png_depth::depth_png_bytes(&path, depth, DepthPng::Gray16, unit_mm)?, path))
    })
}

/// Renders frames `0..count` of stream `seed` into `dir` (created if needed), `encode` giving
/// frame `i`'s file.
fn render_split(
    dir: &Path,
    config: &SynthConfig,
    seed: u64,
    count: usize,
    progress: &(dyn Fn(usize) + Sync),
    encode: &EncodeFrame,
) -> Result<SplitSummary, DataError> {
    std::fs::create_dir_all(dir).map_err(|e| DataError::io(dir, e))?;
    let samples = render_frames(config, seed, count, progress, encode)?;
    let hidden = samples.iter().flat_map(|s| s.visible).filter(|v| !v).count();
    let occluded_fraction = hidden as f64 / (count * JOINT_COUNT).max(1) as f64;
    Ok(SplitSummary { samples, occluded_fraction })
}

/// Renders frames `0..count` of stream `seed` in parallel (a synthesizer per thread), `encode`
/// giving frame `i`'s file, written through one [`AtomicBatch`]; `progress` is called with the
/// number of frames encoded. The samples come back in order; on an error no file of a batch
/// not yet made durable is left, under its name or a temporary one.
pub(crate) fn render_frames(
    config: &SynthConfig,
    seed: u64,
    count: usize,
    progress: &(dyn Fn(usize) + Sync),
    encode: &EncodeFrame,
) -> Result<Vec<SynthSample>, DataError> {
    let done = AtomicUsize::new(0);
    let files = AtomicBatch::new();
    let samples = (0..count)
        .into_par_iter()
        .map_init(
            || Synthesizer::new(config.clone()),
            |synth, i| {
                let sample = synth.generate(seed, i as u64);
                let (bytes, path) = encode(i, synth.depth())?;
                files.write(&path, &bytes).map_err(|(path, e)| DataError::io(&path, e))?;
                progress(done.fetch_add(1, Ordering::Relaxed) + 1);
                Ok(sample)
            },
        )
        .collect::<Result<Vec<_>, DataError>>()?;
    files.finish().map_err(|(path, e)| DataError::io(&path, e))?;
    Ok(samples)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A split that fails part-way (frame 100 cannot be encoded) is an error naming that frame's
    /// file; the frames of batches already made durable keep their names, and nothing else is
    /// left: no temporary file, no frame of the unfinished batch.
    #[test]
    fn a_failed_split_leaves_whole_batches_and_no_temporary_files() {
        let dir = std::env::temp_dir().join(format!("handtree-split-fail-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let config = SynthConfig { width: 64, height: 48, ..SynthConfig::default() };
        let bad = dir.join(nyu::depth_file_name(0, 100));
        let err = render_split(&dir, &config, 1, 300, &|_| {}, &|i, depth| {
            let path = dir.join(nyu::depth_file_name(0, i));
            match i {
                100 => Err(DataError::format(&path, "cannot be encoded")),
                _ => Ok((nyu::depth_bytes(&path, depth)?, path)),
            }
        })
        .unwrap_err();
        assert!(err.to_string().contains(&bad.display().to_string()), "{err}");
        let names: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert!(names.iter().all(|n| !n.starts_with('.')), "temporary files left: {names:?}");
        assert_eq!(names.len() % AtomicBatch::SIZE, 0, "only whole batches: {}", names.len());
        for n in &names {
            let frame = nyu::read_depth(&dir.join(n)).unwrap();
            assert_eq!((frame.width(), frame.height()), (64, 48), "{n}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
