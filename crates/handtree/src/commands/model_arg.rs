//! `--model RUN`, shared by the verbs that run a trained model (`predict`, `test`, `live`,
//! `eval`): a run folder, or, when absent, the model shipped in the repository
//! (`models/handtree-synth-v1`, docs/model.md), checked against its `SHA256SUMS` first.

use std::path::{Path, PathBuf};

use anyhow::{Result, anyhow};
use clap::Args;
use handtree_model::inference::Predictor;
use handtree_model::run_dir::RunDir;

/// The shipped model's folder, relative to the repository root.
pub const SHIPPED_MODEL: &str = "models/handtree-synth-v1";

/// How to get the shipped model back, for its errors.
const RESTORE: &str = "restore it with `git checkout -- models/handtree-synth-v1` (a fresh clone \
     has it), or train it again with scripts/train-shipped-model.sh (docs/model.md); or give \
     --model RUN";

/// The trained model a verb runs.
#[derive(Args, Debug, Clone, Default)]
pub struct ModelArg {
    /// The trained run folder (default: the model shipped in models/handtree-synth-v1).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// More crops of each frame on the depth path, each at the palm centre the last one's joints
    /// give, the pose their mean (default: the run's `model.recentre`; the shipped model's is 2).
    /// 0 is one crop, the fastest: each crop costs one more pose pass a frame.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u8).range(0..=handtree_model::model_config::MAX_RECENTRE as i64))]
    pub recentre: Option<u8>,
    /// Test-time turns of each re-centred crop, degrees in its plane, comma-separated (e.g.
    /// `-10,10`), or `none` (default: the run's `model.turns_deg`). The pose is the mean of every
    /// view's joints; each turn costs one more pose pass per re-centred crop.
    #[arg(long, value_name = "DEG,...|none", value_parser = parse_turns, allow_hyphen_values = true)]
    pub turns: Option<Turns>,
}

/// `--turns`: the degrees given (empty for `none`).
#[derive(Debug, Clone, PartialEq)]
pub struct Turns(pub Vec<f64>);

/// Parses `--turns`: `none`, or comma-separated degrees checked as the configuration's are.
fn parse_turns(s: &str) -> Result<Turns, String> {
    if s == "none" {
        return Ok(Turns(Vec::new()));
    }
    let turns = s
        .split(',')
        .map(|d| d.trim().parse::<f64>().map_err(|_| format!("{d:?} is not a number of degrees")))
        .collect::<Result<Vec<_>, _>>()?;
    handtree_model::model_config::check_turns(&turns)?;
    Ok(Turns(turns))
}

impl ModelArg {
    /// The run folder: `--model`, or the shipped model (said once on stderr).
    pub fn resolve(&self) -> Result<PathBuf> {
        match &self.model {
            Some(dir) => Ok(dir.clone()),
            None => shipped_model(),
        }
    }

    /// `predictor` with `--recentre` and `--turns` where they are given.
    pub fn apply(&self, predictor: Predictor) -> Predictor {
        let predictor = match self.recentre {
            Some(n) => predictor.with_recentre(usize::from(n)),
            None => predictor,
        };
        match &self.turns {
            Some(Turns(turns)) => predictor.with_turns(turns.clone()),
            None => predictor,
        }
    }
}

/// The shipped model's folder, checked: in the current folder's `models/`, else in the
/// repository this binary was built from.
pub fn shipped_model() -> Result<PathBuf> {
    let built_from = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(SHIPPED_MODEL);
    let dir =
        [PathBuf::from(SHIPPED_MODEL), built_from].into_iter().find(|d| d.is_dir()).ok_or_else(|| {
            anyhow!("no --model given, and the shipped model {SHIPPED_MODEL} is not here: {RESTORE}")
        })?;
    RunDir::new(&dir).verify_checksums().map_err(|e| anyhow!("the shipped model: {e}: {RESTORE}"))?;
    eprintln!("no --model given: using the shipped model {} (docs/model.md)", dir.display());
    Ok(dir)
}
