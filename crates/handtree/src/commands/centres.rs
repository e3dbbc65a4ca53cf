//! `--centre depth|file|ground-truth` with `--centres FILE` and `--centres-format uvd|xyz`,
//! shared by the verbs that run a model on frames: one resolution step from the arguments to
//! the strategy and, for `file`, the centres (camera mm).

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::Args;
use handtree_core::CameraIntrinsics;
use handtree_data::{CentreFormat, CentreStrategy, read_centres};

/// How the hand centre of each frame is found.
#[derive(Args, Debug, Clone)]
pub struct CentreArgs {
    /// depth: from the frame alone (the estimate refined by the run's centre network), what a
    /// user has; file: the --centres file; ground-truth: the labels' palm centre, a diagnostic,
    /// labelled so in every output.
    #[arg(long, default_value = "depth", value_parser = parse_strategy)]
    pub centre: CentreStrategy,
    /// Hand centres, one line per frame in order (REN's uvd or V2V-PoseNet's xyz files);
    /// implies --centre file.
    #[arg(long)]
    pub centres: Option<PathBuf>,
    /// Coordinates of the centres file.
    #[arg(long, default_value = "uvd", value_parser = ["uvd", "xyz"])]
    pub centres_format: String,
}

impl CentreArgs {
    /// The run's own depth-only centres (what `--centre` defaults to).
    pub fn depth() -> Self {
        Self { centre: CentreStrategy::Depth, centres: None, centres_format: "uvd".into() }
    }
}

fn parse_strategy(s: &str) -> Result<CentreStrategy, String> {
    s.parse().map_err(|e: handtree_core::UnknownName| e.to_string())
}

/// A resolved centre choice.
pub struct Centres {
    /// The strategy.
    pub strategy: CentreStrategy,
    /// For `file`: the centres (camera mm), `None` where a line reads `invalid`.
    pub given: Option<Vec<Option<[f64; 3]>>>,
}

impl CentreArgs {
    /// Resolves the arguments, reading the centres file (uvd converted with `camera`) and
    /// checking it has at least `frames` lines.
    pub fn resolve(&self, camera: &CameraIntrinsics, frames: Option<usize>) -> Result<Centres> {
        let strategy = if self.centres.is_some() { CentreStrategy::File } else { self.centre };
        match (strategy, &self.centres) {
            (CentreStrategy::File, None) => bail!("--centre file needs --centres FILE"),
            (CentreStrategy::File, Some(path)) if self.centre == CentreStrategy::GroundTruth => {
                bail!("{}: --centres conflicts with --centre ground-truth", path.display())
            }
            (CentreStrategy::File, Some(path)) => {
                let format = if self.centres_format == "xyz" { CentreFormat::Xyz } else { CentreFormat::Uvd };
                let c = read_centres(path, format, camera)?;
                if let Some(n) = frames.filter(|&n| c.len() < n) {
                    bail!("{}: {} centres for {n} frames (one line per frame)", path.display(), c.len());
                }
                Ok(Centres { strategy, given: Some(c) })
            }
            _ => Ok(Centres { strategy, given: None }),
        }
    }
}
