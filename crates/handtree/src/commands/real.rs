//! The real NYU frames shipped in `data/nyu/real` through a run, on the user's path (the NYU
//! reader, depth-only centres refined by the run's centre network, no labels read before the
//! score): the check that `eval --model` and `demo` print beside the synthetic numbers.

use anyhow::{Context, Result};
use handtree_core::{Dataset, write_atomic};
use handtree_data::CentreStrategy;
use handtree_eval::{RealFrames, RealScore};
use handtree_model::inference::Predictor;

use crate::commands::camera::CameraArg;
use crate::commands::predict::predict_files;
use crate::project_data::project_data_dir;

/// The shipped real frames' folder, if the project's data is found.
pub fn real_frames_dir() -> Option<std::path::PathBuf> {
    project_data_dir().map(|d| d.join("nyu").join("real")).filter(|d| d.is_dir())
}

/// Scores `predictor` on the shipped real frames and writes `real_nyu.json` into `report_dir`;
/// `None` where the data is not found or the run lacks NYU's finger joints (said on stderr).
pub fn score_real_frames(predictor: &Predictor, report_dir: &std::path::Path) -> Result<Option<RealScore>> {
    let Some(dir) = real_frames_dir() else {
        eprintln!(
            "note: data/nyu/real not found: no real-frame check (set HANDTREE_DATA to the project's data/)"
        );
        return Ok(None);
    };
    let frames = RealFrames::open(&dir)?;
    let layout = predictor.model().config.model.joints;
    let localiser = predictor.model().localiser_for(CentreStrategy::Depth, None)?;
    let predicted = predict_files(
        predictor,
        &CameraArg::default().resolve(Some(Dataset::Nyu))?,
        &frames.paths,
        &localiser,
    )?;
    let joints: Vec<Vec<[f64; 3]>> = predicted.into_iter().map(|p| p.joints).collect();
    let score = match frames.score(layout, &joints) {
        Ok(score) => score,
        Err(handtree_eval::RealFramesError::Layout(l)) => {
            eprintln!("note: a run of layout {l} has none of NYU's finger joints: no real-frame check");
            return Ok(None);
        }
        Err(e) => return Err(e.into()),
    };
    let text = serde_json::to_string_pretty(&score)?;
    let path = report_dir.join("real_nyu.json");
    write_atomic(&path, text.as_bytes()).with_context(|| format!("{}: cannot write", path.display()))?;
    Ok(Some(score))
}
