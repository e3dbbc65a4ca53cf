//! Scoring several methods' result files against one ground truth, the field's protocol:
//! uvd -> camera mm with the dataset's camera, Euclidean error per joint, mean 3D error,
//! per-joint mean error and the max-error, mean-error and per-joint success-rate curves.

use std::path::{Path, PathBuf};
use std::str::FromStr;

use handtree_core::dataset::NYU_PAPER_11;
use handtree_core::{CameraIntrinsics, Dataset, EvalJoint, JointLayout};
use rayon::prelude::*;
use serde::Serialize;

use crate::metrics::{JointErrors, default_thresholds, success_rate, to_xyz};
use crate::result_file::{PoseTable, ResultFileError};

/// Which of the dataset's evaluation joints are scored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum JointSubset {
    /// All joints of the result files (NYU 14, ICVL 16, MSRA 21).
    #[default]
    All,
    /// The paper's 11 NYU joints (see [`NYU_PAPER_11`]).
    Paper11,
}

impl FromStr for JointSubset {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "all" => Ok(JointSubset::All),
            "paper11" => Ok(JointSubset::Paper11),
            _ => Err(format!("unknown joint subset {s:?} (known: all, paper11)")),
        }
    }
}

impl JointSubset {
    /// The name used on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            JointSubset::All => "all",
            JointSubset::Paper11 => "paper11",
        }
    }

    /// Indices into the dataset's evaluation joints, or `None` where the subset does not apply.
    fn indices(self, dataset: Dataset) -> Option<Vec<usize>> {
        match (self, dataset) {
            (JointSubset::All, d) => Some((0..d.eval_joints().len()).collect()),
            (JointSubset::Paper11, Dataset::Nyu) => Some(NYU_PAPER_11.to_vec()),
            (JointSubset::Paper11, _) => None,
        }
    }
}

/// One method to score: a display name and its result file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Prediction {
    /// The name shown in tables and legends.
    pub name: String,
    /// The result file (the field's uvd format).
    pub path: PathBuf,
}

impl Prediction {
    /// Parses `NAME=FILE`, or a bare `FILE` named by [`method_name_from_path`].
    pub fn from_arg(arg: &str) -> Self {
        match arg.split_once('=') {
            Some((name, path)) if !name.is_empty() && !path.is_empty() => {
                Prediction { name: name.to_string(), path: PathBuf::from(path) }
            }
            _ => {
                let path = PathBuf::from(arg);
                Prediction { name: method_name_from_path(&path), path }
            }
        }
    }
}

/// A display name from a result file's name: the stem, with the field's
/// `VENUEyy_DATASET_` prefix (as in `ICCVW17_NYU_DeepPrior++.txt`) removed and `_` shown as `-`.
pub fn method_name_from_path(path: &Path) -> String {
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let mut parts = stem.splitn(3, '_');
    let (venue, dataset, rest) = (parts.next(), parts.next(), parts.next());
    let is_venue = |v: &str| {
        let digits = v.bytes().rev().take_while(u8::is_ascii_digit).count();
        digits == 2 && v.len() > 2 && v[..v.len() - 2].bytes().all(|b| b.is_ascii_uppercase())
    };
    match (venue, dataset, rest) {
        (Some(v), Some(d), Some(rest)) if is_venue(v) && d.parse::<Dataset>().is_ok() => {
            rest.replace('_', "-")
        }
        _ => stem,
    }
}

/// The scores of one method.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MethodScore {
    /// Display name.
    pub name: String,
    /// The result file.
    pub file: PathBuf,
    /// Frames scored.
    pub frames: usize,
    /// Mean 3D error over all frames and scored joints (mm).
    pub mean_error_mm: f64,
    /// Mean error of each scored joint (mm).
    pub per_joint_mean_mm: Vec<f64>,
    /// Fraction of frames whose worst joint error is <= each threshold.
    pub success_max: Vec<f64>,
    /// Fraction of frames whose mean joint error is <= each threshold.
    pub success_mean: Vec<f64>,
    /// Per scored joint: fraction of frames whose error of that joint is <= each threshold.
    pub success_per_joint: Vec<Vec<f64>>,
}

impl MethodScore {
    /// Scores one method from its per-joint errors.
    pub fn from_errors(name: &str, file: &Path, errors: &JointErrors, thresholds: &[f64]) -> Self {
        MethodScore {
            name: name.to_string(),
            file: file.to_path_buf(),
            frames: errors.frames(),
            mean_error_mm: errors.mean(),
            per_joint_mean_mm: errors.per_joint_mean(),
            success_max: success_rate(errors.frame_max(), thresholds),
            success_mean: success_rate(errors.frame_mean(), thresholds),
            success_per_joint: (0..errors.joints())
                .map(|j| success_rate(errors.column(j), thresholds))
                .collect(),
        }
    }

    /// The max-error success rate at threshold `t` mm (must be one of the thresholds).
    pub fn success_max_at(&self, thresholds: &[f64], t: f64) -> Option<f64> {
        thresholds.iter().position(|&x| x == t).map(|i| self.success_max[i])
    }
}

/// Several methods scored on one ground truth.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Evaluation {
    /// The dataset (camera and joint layout).
    pub dataset: String,
    /// The scored joint subset.
    pub joint_subset: String,
    /// The ground-truth file.
    pub ground_truth: PathBuf,
    /// Names of the scored joints, in order.
    pub joint_names: Vec<String>,
    /// Short labels of the scored joints (the field's figure labels).
    pub joint_labels: Vec<String>,
    /// Thresholds of every success-rate curve (mm).
    pub thresholds_mm: Vec<f64>,
    /// One entry per method, in the order given.
    pub methods: Vec<MethodScore>,
}

/// Why an evaluation could not be done.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// A result or ground-truth file is unreadable or malformed.
    #[error(transparent)]
    File(#[from] ResultFileError),
    /// A prediction has a different number of frames than the ground truth.
    #[error("{}: {found} frames, but the ground truth {} has {expected}", path.display(), gt.display())]
    FrameCount {
        /// The prediction file.
        path: PathBuf,
        /// Its frame count.
        found: usize,
        /// The ground-truth file.
        gt: PathBuf,
        /// The ground truth's frame count.
        expected: usize,
    },
    /// The joint subset is not defined for the dataset.
    #[error("joint subset {subset} is not defined for {dataset} (only for nyu)")]
    Subset {
        /// The subset.
        subset: &'static str,
        /// The dataset.
        dataset: Dataset,
    },
    /// Nothing to score.
    #[error("no prediction files given")]
    NoPredictions,
}

impl Evaluation {
    /// An evaluation of already scored methods on every joint of `layout` (e.g. a trained
    /// model on its held-out set of `data`, scored from its joint errors). Joints carry the
    /// field's short labels where `layout` is a dataset's evaluation layout.
    pub fn from_scores(
        data: &str,
        layout: JointLayout,
        ground_truth: &Path,
        methods: Vec<MethodScore>,
    ) -> Self {
        let names = layout.hand().names;
        let labels: Vec<String> = match Dataset::ALL.into_iter().find(|d| d.eval_layout() == layout) {
            Some(d) => d.eval_joints().iter().map(|j| j.short.to_string()).collect(),
            None => names.iter().map(|n| n.to_string()).collect(),
        };
        Evaluation {
            dataset: data.to_string(),
            joint_subset: JointSubset::All.name().to_string(),
            ground_truth: ground_truth.to_path_buf(),
            joint_names: names.iter().map(|n| n.to_string()).collect(),
            joint_labels: labels,
            thresholds_mm: default_thresholds(),
            methods,
        }
    }
}

/// Reads the ground truth and every prediction (in parallel) and scores them, the uvd files
/// turned into mm with the camera the field's scripts use for `dataset`
/// ([`Dataset::eval_camera`]).
pub fn evaluate(
    dataset: Dataset,
    ground_truth: &Path,
    predictions: &[Prediction],
    subset: JointSubset,
) -> Result<Evaluation, EvalError> {
    evaluate_in(dataset, dataset.eval_camera(), ground_truth, predictions, subset)
}

/// [`evaluate`] for uvd files of another camera (`camera`: pixels, with the depth in mm), as
/// `handtree predict --camera` writes them for a user's own sensor; `dataset` names the
/// joints. The sign of `fy` does not change a distance.
pub fn evaluate_in(
    dataset: Dataset,
    camera: CameraIntrinsics,
    ground_truth: &Path,
    predictions: &[Prediction],
    subset: JointSubset,
) -> Result<Evaluation, EvalError> {
    if predictions.is_empty() {
        return Err(EvalError::NoPredictions);
    }
    let indices = subset.indices(dataset).ok_or(EvalError::Subset { subset: subset.name(), dataset })?;
    let joints = dataset.eval_joints().len();
    let (gt, preds) = rayon::join(
        || PoseTable::read(ground_truth, joints),
        || predictions.par_iter().map(|p| PoseTable::read(&p.path, joints)).collect::<Vec<_>>(),
    );
    let gt = gt?;
    let preds = preds.into_iter().collect::<Result<Vec<_>, _>>()?;
    for (p, table) in predictions.iter().zip(&preds) {
        if table.frames() != gt.frames() {
            return Err(EvalError::FrameCount {
                path: p.path.clone(),
                found: table.frames(),
                gt: ground_truth.to_path_buf(),
                expected: gt.frames(),
            });
        }
    }
    let gt_xyz = to_xyz(&gt, &camera);
    let thresholds = default_thresholds();
    let methods = predictions
        .par_iter()
        .zip(&preds)
        .map(|(p, table)| {
            let errors = JointErrors::between(joints, &gt_xyz, &to_xyz(table, &camera));
            let errors = if subset == JointSubset::All { errors } else { errors.select(&indices) };
            MethodScore::from_errors(&p.name, &p.path, &errors, &thresholds)
        })
        .collect();
    let all = dataset.eval_joints();
    let chosen: Vec<&EvalJoint> = indices.iter().map(|&i| &all[i]).collect();
    Ok(Evaluation {
        dataset: dataset.name().to_string(),
        joint_subset: subset.name().to_string(),
        ground_truth: ground_truth.to_path_buf(),
        joint_names: chosen.iter().map(|j| j.name.to_string()).collect(),
        joint_labels: chosen.iter().map(|j| j.short.to_string()).collect(),
        thresholds_mm: thresholds,
        methods,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_from_the_fields_file_names() {
        let n = |s: &str| method_name_from_path(Path::new(s));
        assert_eq!(n("results/ICCVW17_NYU_DeepPrior++.txt"), "DeepPrior++");
        assert_eq!(n("CVPR18_NYU_V2V_PoseNet.txt"), "V2V-PoseNet");
        assert_eq!(n("NEUCOM18_NYU_Pose_REN.txt"), "Pose-REN");
        assert_eq!(n("ICCV19_ICVL_A2J.txt"), "A2J");
        assert_eq!(n("my_method.txt"), "my_method");
        assert_eq!(Prediction::from_arg("Ours=a/b.txt").name, "Ours");
        assert_eq!(Prediction::from_arg("a/b.txt").path, PathBuf::from("a/b.txt"));
    }

    /// Result files in a user's camera are turned into mm with that camera: a prediction 10 mm
    /// off every joint along x scores 10 mm there, and otherwise through NYU's camera.
    #[test]
    fn uvd_files_of_another_camera_are_scored_in_its_mm() {
        let camera = CameraIntrinsics { fx: 383.0, fy: -383.0, cx: 318.0, cy: 242.0 };
        let dir = tempfile::tempdir().unwrap();
        let line = |shift_mm: f64, frame: usize| {
            (0..21)
                .map(|j| {
                    let xyz = [
                        -40.0 + 4.0 * j as f64 + shift_mm,
                        25.0 - 3.0 * frame as f64,
                        480.0 + 2.0 * j as f64,
                    ];
                    let [u, v, d] = camera.xyz_to_uvd(xyz);
                    format!("{u:.4} {v:.4} {d:.4}")
                })
                .collect::<Vec<_>>()
                .join(" ")
        };
        let write = |name: &str, shift: f64| {
            let path = dir.path().join(name);
            std::fs::write(&path, (0..4).map(|f| line(shift, f) + "\n").collect::<String>()).unwrap();
            path
        };
        let (gt, pred) = (write("gt.txt", 0.0), write("pred.txt", 10.0));
        let preds = [Prediction { name: "off".into(), path: pred }];
        let mean = |e: Evaluation| e.methods[0].mean_error_mm;
        let ours = mean(evaluate_in(Dataset::Synth, camera, &gt, &preds, JointSubset::All).unwrap());
        assert!((ours - 10.0).abs() < 1e-3, "{ours}");
        let nyu = mean(evaluate(Dataset::Synth, &gt, &preds, JointSubset::All).unwrap());
        assert!((nyu - 10.0 * 383.0 / CameraIntrinsics::NYU.fx).abs() < 0.05, "{nyu}");
    }
}
