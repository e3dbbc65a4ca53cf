//! Synthetic hands on disk, in NYU's format (`depth_1_<n>.png` + `joint_data.mat` with the 21
//! canonical joints), so that the NYU reader and every tool downstream read them unchanged.
//! Frames are rendered and encoded in parallel; each file is written atomically.

use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use handtree_core::JOINT_COUNT;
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
    std::fs::create_dir_all(dir).map_err(|e| DataError::io(dir, e))?;
    let done = AtomicUsize::new(0);
    let samples: Vec<SynthSample> = (0..count)
        .into_par_iter()
        .map_init(
            || Synthesizer::new(config.clone()),
            |synth, i| {
                let sample = synth.generate(seed, i as u64);
                nyu::write_depth(&dir.join(nyu::depth_file_name(0, i)), synth.depth())?;
                progress(done.fetch_add(1, Ordering::Relaxed) + 1);
                Ok(sample)
            },
        )
        .collect::<Result<_, DataError>>()?;
    let uvd = samples.iter().flat_map(|s| s.uvd).collect();
    let xyz = samples.iter().flat_map(|s| s.joints).collect();
    NyuLabels::new(1, count, JOINT_COUNT, uvd, xyz).write(&dir.join("joint_data.mat"), true)?;
    let hidden = samples.iter().flat_map(|s| s.visible).filter(|v| !v).count();
    let occluded_fraction = hidden as f64 / (count * JOINT_COUNT).max(1) as f64;
    Ok(SplitSummary { samples, occluded_fraction })
}
