//! The real labelled NYU frames shipped in `data/nyu/real` (the raw test frame 1 and five frames
//! rebuilt from DeepModel's published crops; `data/nyu/real/rebuild.py` says how) and the scoring
//! of a run's predictions on them.
//!
//! They are a check shown beside every synthetic number, never a target to tune to: six frames
//! say whether a model trained on synthetic hands transfers at all, not how well. A run is scored
//! on NYU's 14 evaluated joints where it predicts all of them, else on the 11 finger joints
//! ([`NYU_PAPER_11`]: tips, PIPs, thumb IP and MCP), which a canonical 21-joint hand has.

use std::path::{Path, PathBuf};

use handtree_core::dataset::NYU_PAPER_11;
use handtree_core::{Dataset, JointLayout};
use serde::Serialize;

use crate::metrics::JointErrors;
use crate::result_file::{PoseTable, ResultFileError};

/// The list of frames in the folder, one file name a line.
pub const FRAMES_FILE: &str = "frames.txt";
/// Their labels: NYU's 14 evaluated joints, uvd, one line a frame in the list's order.
pub const LABELS_FILE: &str = "labels_uvd.txt";

/// Why the real frames could not be read or scored.
#[derive(Debug, thiserror::Error)]
pub enum RealFramesError {
    /// The list is missing or unreadable.
    #[error("{path}: cannot read the frame list: {source}")]
    List {
        /// The list file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The labels are missing or malformed.
    #[error(transparent)]
    Labels(#[from] ResultFileError),
    /// The list and the labels differ in length.
    #[error("{list}: {frames} frames, but {labels} has {lines} lines")]
    Count {
        /// The list file.
        list: PathBuf,
        /// Frames listed.
        frames: usize,
        /// The labels file.
        labels: PathBuf,
        /// Label lines.
        lines: usize,
    },
    /// The run predicts too few of NYU's joints to be scored.
    #[error("a run of layout {0} lacks NYU's finger joints: it cannot be scored on the real NYU frames")]
    Layout(JointLayout),
    /// The predictions do not match the frames.
    #[error("{predicted} predictions for {frames} real frames")]
    Predictions {
        /// Predictions given.
        predicted: usize,
        /// Frames in the set.
        frames: usize,
    },
}

/// The shipped real frames: their depth files (NYU's format and camera) and labels.
#[derive(Debug, Clone)]
pub struct RealFrames {
    /// The folder.
    pub dir: PathBuf,
    /// The depth files, in order.
    pub paths: Vec<PathBuf>,
    /// The labels (NYU 14, uvd).
    pub labels: PoseTable,
}

/// A run's score on the real frames.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RealScore {
    /// Which joints were scored: `nyu14` or `finger11`.
    pub joints: &'static str,
    /// The frames' file names, in order.
    pub frames: Vec<String>,
    /// Per frame the mean 3D error over the scored joints (mm).
    pub per_frame_mm: Vec<f64>,
    /// The mean over frames and joints (mm).
    pub mean_mm: f64,
    /// The worst frame's mean error (mm).
    pub worst_frame_mm: f64,
    /// Where the 14 joints were scored, the same on the 11 finger joints alone (the figure
    /// runs without NYU's wrist sides and palm point are compared on).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub finger11: Option<Box<RealScore>>,
}

impl RealFrames {
    /// Reads the set in `dir` ([`FRAMES_FILE`], [`LABELS_FILE`]).
    pub fn open(dir: &Path) -> Result<Self, RealFramesError> {
        let list = dir.join(FRAMES_FILE);
        let text = std::fs::read_to_string(&list)
            .map_err(|source| RealFramesError::List { path: list.clone(), source })?;
        let paths: Vec<PathBuf> =
            text.lines().map(str::trim).filter(|l| !l.is_empty()).map(|l| dir.join(l)).collect();
        let labels_path = dir.join(LABELS_FILE);
        let labels = PoseTable::read(&labels_path, Dataset::Nyu.eval_joints().len())?;
        if labels.frames() != paths.len() {
            return Err(RealFramesError::Count {
                list,
                frames: paths.len(),
                labels: labels_path,
                lines: labels.frames(),
            });
        }
        Ok(Self { dir: dir.to_path_buf(), paths, labels })
    }

    /// Scores predictions (camera mm, one list per frame in the run's `layout`) against the
    /// labels, on NYU's 14 joints where the layout has them all, else on the 11 finger joints.
    pub fn score(
        &self,
        layout: JointLayout,
        predicted: &[Vec<[f64; 3]>],
    ) -> Result<RealScore, RealFramesError> {
        if predicted.len() != self.paths.len() {
            return Err(RealFramesError::Predictions {
                predicted: predicted.len(),
                frames: self.paths.len(),
            });
        }
        let partial = JointLayout::Nyu14.partial_selection_from(layout);
        let (name, scored): (&'static str, Vec<usize>) = if partial.iter().all(Option::is_some) {
            ("nyu14", (0..partial.len()).collect())
        } else if NYU_PAPER_11.iter().all(|&j| partial[j].is_some()) {
            ("finger11", NYU_PAPER_11.to_vec())
        } else {
            return Err(RealFramesError::Layout(layout));
        };
        let score_on = |name: &'static str, scored: &[usize]| {
            let camera = Dataset::Nyu.camera();
            let mut truth = Vec::with_capacity(predicted.len() * scored.len());
            let mut guess = Vec::with_capacity(truth.capacity());
            for (f, joints) in predicted.iter().enumerate() {
                let labels = self.labels.frame(f);
                for &j in scored {
                    truth.push(camera.uvd_to_xyz(labels[j]));
                    guess.push(joints[partial[j].expect("checked above")]);
                }
            }
            let errors = JointErrors::between(scored.len(), &truth, &guess);
            let per_frame_mm = errors.frame_mean();
            RealScore {
                joints: name,
                frames: self
                    .paths
                    .iter()
                    .map(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default())
                    .collect(),
                worst_frame_mm: per_frame_mm.iter().copied().fold(0.0, f64::max),
                mean_mm: errors.mean(),
                per_frame_mm,
                finger11: None,
            }
        };
        let mut score = score_on(name, &scored);
        if name == "nyu14" {
            score.finger11 = Some(Box::new(score_on("finger11", &NYU_PAPER_11)));
        }
        Ok(score)
    }
}

impl RealScore {
    /// One line for a table: mean, worst frame and every frame (mm).
    pub fn line(&self) -> String {
        let frames: Vec<String> = self.per_frame_mm.iter().map(|e| format!("{e:.1}")).collect();
        let line = format!(
            "real NYU frames ({}, {}): {:.1} mm mean, worst frame {:.1} mm [{}]",
            self.frames.len(),
            self.joints,
            self.mean_mm,
            self.worst_frame_mm,
            frames.join(" ")
        );
        match &self.finger11 {
            Some(f) => format!("{line}; {}", f.line()),
            None => line,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_set(dir: &Path, labels: &[[f64; 3]], frames: &[&str]) {
        std::fs::write(dir.join(FRAMES_FILE), frames.join("\n") + "\n").unwrap();
        PoseTable::new(14, labels.to_vec()).write(&dir.join(LABELS_FILE)).unwrap();
    }

    /// A canonical hand placed on the labels' finger joints scores 0 on the 11 and can't be
    /// scored on 14; one joint moved by 11 mm costs 1 mm of the mean.
    #[test]
    fn scores_a_canonical_run_on_the_finger_joints() {
        let dir = tempfile::tempdir().unwrap();
        let labels: Vec<[f64; 3]> = (0..14).map(|j| [200.0 + 5.0 * j as f64, 240.0, 700.0]).collect();
        write_set(dir.path(), &labels, &["a.png"]);
        let set = RealFrames::open(dir.path()).unwrap();
        let camera = Dataset::Nyu.camera();
        let partial = JointLayout::Nyu14.partial_selection_from(JointLayout::Canonical21);
        let mut joints = vec![[0.0; 3]; 21];
        for (j, c) in partial.iter().enumerate() {
            if let Some(c) = c {
                joints[*c] = camera.uvd_to_xyz(labels[j]);
            }
        }
        let score = set.score(JointLayout::Canonical21, &[joints.clone()]).unwrap();
        assert_eq!(score.joints, "finger11");
        assert!(score.mean_mm < 1e-9, "{score:?}");
        joints[partial[0].unwrap()][2] += 11.0;
        let score = set.score(JointLayout::Canonical21, &[joints]).unwrap();
        assert!((score.mean_mm - 1.0).abs() < 1e-9 && (score.worst_frame_mm - 1.0).abs() < 1e-9);
        // An NYU-14 run is scored on all 14.
        let mut nyu: Vec<[f64; 3]> = labels.iter().map(|&p| camera.uvd_to_xyz(p)).collect();
        nyu[13][0] += 14.0; // the palm point off by 14 mm: 1 mm on the 14, nothing on the 11
        let score = set.score(JointLayout::Nyu14, &[nyu]).unwrap();
        assert_eq!(score.joints, "nyu14");
        assert!((score.mean_mm - 1.0).abs() < 1e-9, "{score:?}");
        let fingers = score.finger11.as_ref().expect("the 11 finger joints beside the 14");
        assert!(
            fingers.mean_mm < 1e-9 && score.line().contains("; real NYU frames (1, finger11)"),
            "{}",
            score.line()
        );
    }

    #[test]
    fn a_list_and_labels_of_different_lengths_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        write_set(dir.path(), &[[1.0, 2.0, 700.0]; 14], &["a.png", "b.png"]);
        let e = RealFrames::open(dir.path()).unwrap_err().to_string();
        assert!(e.contains("frames.txt: 2 frames") && e.contains("1 lines"), "{e}");
        let e = RealFrames::open(&dir.path().join("missing")).unwrap_err().to_string();
        assert!(e.contains("frames.txt: cannot read"), "{e}");
    }

    /// The shipped set reads: six frames, every file there.
    #[test]
    fn the_shipped_set_reads() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/nyu/real");
        let set = RealFrames::open(&dir).unwrap();
        assert_eq!(set.paths.len(), 6);
        assert!(set.paths.iter().all(|p| p.is_file()), "{:?}", set.paths);
    }
}
