//! The public datasets' folder layouts as distributed, and their protocols' splits: where a
//! dataset's training and test frames are under its root folder, in the field's frame order.
//!
//! - NYU: `train/` and `test/`, each `joint_data.mat` + `depth_<kinect>_<frame:07>.png`. The
//!   paper trains on all three kinects of `train/`; the field tests on kinect 1 of `test/`.
//! - ICVL: `Training/labels.txt` + `Training/Depth/...`; `Testing/test_seq_1.txt`,
//!   `Testing/test_seq_2.txt` + `Testing/Depth/...` (the field's 1596 test frames, in order).
//! - MSRA 2015: `P0`..`P8/<gesture>/NNNNNN_depth.bin` + `joint.txt`; leave one subject out.
//! - HANDS2017: `training/Training_Annotation.txt` + `training/images/`; the test frames
//!   `frame/BoundingBox.txt` + `frame/images/`, labelled by `frame/Test_Annotation.txt` where a
//!   copy has it, else the training file's last 5 % are the labelled test split (`hands2017`).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use handtree_core::Dataset;

use crate::error::DataError;
use crate::frames::{FrameSource, IcvlSet, MsraSet};
use crate::hands2017::{self, Hands2017Set};
use crate::icvl;
use crate::msra::SUBJECTS;
use crate::nyu::{NyuDir, depth_file_name};

/// A labelled split of a dataset, with the name messages give it.
#[derive(Clone)]
pub struct Split {
    /// The frames.
    pub frames: Arc<dyn FrameSource + Send>,
    /// A folder or file naming the split in messages.
    pub name: String,
}

/// The training and test splits of a dataset's protocol.
#[derive(Clone)]
pub struct Splits {
    /// Training frames.
    pub train: Split,
    /// Test frames (labelled).
    pub test: Split,
}

fn split(frames: impl FrameSource + Send + 'static, name: &Path) -> Split {
    Split { frames: Arc::new(frames), name: name.display().to_string() }
}

/// The MSRA subject a fold tests on, checked against the subjects present; a subject folder
/// without frames is an error too (a half-copied dataset would silently change the protocol).
pub fn check_subject(root: &Path, set: &MsraSet, test_subject: Option<usize>) -> Result<usize, DataError> {
    for s in 0..SUBJECTS {
        let dir = root.join(format!("P{s}"));
        if dir.is_dir() && !set.frames.iter().any(|f| f.subject == s) {
            return Err(DataError::format(&dir, "subject folder with no frames (no <gesture>/joint.txt)"));
        }
    }
    let k = test_subject.ok_or_else(|| {
        DataError::format(root, "MSRA's protocol is leave-one-subject-out: give the test subject (0-8)")
    })?;
    if k >= SUBJECTS {
        return Err(DataError::format(root, format!("test subject {k} out of range (MSRA has P0..P8)")));
    }
    if !set.frames.iter().any(|f| f.subject == k) {
        return Err(DataError::format(&root.join(format!("P{k}")), "no frames for the test subject"));
    }
    Ok(k)
}

/// Opens the labelled splits of `dataset` under `root`. MSRA needs `test_subject`; the others
/// ignore it. Every label file is read and checked (frames are read when needed).
pub fn open_splits(dataset: Dataset, root: &Path, test_subject: Option<usize>) -> Result<Splits, DataError> {
    match dataset {
        Dataset::Nyu | Dataset::Synth => {
            let (train, test) = (root.join("train"), root.join("test"));
            Ok(Splits {
                train: split(NyuDir::open_all_kinects(&train)?, &train),
                test: split(NyuDir::open(&test, 0)?, &test),
            })
        }
        Dataset::Icvl => {
            let train = root.join("Training");
            let labels = train.join("labels.txt");
            Ok(Splits {
                train: split(IcvlSet::open(&labels, &train.join("Depth"))?, &labels),
                test: split(icvl_test(root)?, &root.join("Testing")),
            })
        }
        Dataset::Msra => {
            let all = MsraSet::open(root)?;
            let k = check_subject(root, &all, test_subject)?;
            let (train, test) = all.fold(k);
            if train.frames.is_empty() {
                return Err(DataError::format(root, format!("no training subjects besides P{k}")));
            }
            Ok(Splits {
                train: Split {
                    frames: Arc::new(train),
                    name: format!("{} (every subject but P{k})", root.display()),
                },
                test: split(test, &root.join(format!("P{k}"))),
            })
        }
        Dataset::Hands2017 => {
            let annotation = root.join(hands2017::TRAINING_ANNOTATION);
            let all = Hands2017Set::open(&annotation, &root.join(hands2017::TRAINING_IMAGES))?;
            let test_labels = root.join(hands2017::TEST_ANNOTATION);
            if test_labels.is_file() {
                let test = Hands2017Set::open(&test_labels, &root.join(hands2017::TEST_IMAGES))?;
                return Ok(Splits { train: split(all, &annotation), test: split(test, &test_labels) });
            }
            let (train, test) = all.split_tail(hands2017::HELD_OUT_FRACTION)?;
            let name = |what: &str| format!("{} ({what})", annotation.display());
            Ok(Splits {
                train: Split { frames: Arc::new(train), name: name("all but its last 5 %") },
                test: Split { frames: Arc::new(test), name: name("its last 5 %, held out") },
            })
        }
    }
}

/// ICVL's test set: `test_seq_1.txt` then `test_seq_2.txt` under `root/Testing`.
fn icvl_test(root: &Path) -> Result<IcvlSet, DataError> {
    let testing = root.join("Testing");
    let mut labels = Vec::new();
    for seq in ["test_seq_1.txt", "test_seq_2.txt"] {
        labels.extend(icvl::read_labels(&testing.join(seq))?);
    }
    Ok(IcvlSet { depth_root: testing.join("Depth"), labels })
}

/// One frame of a test split: its depth file and its 1-based line in the field's files for the
/// whole split (result files, ground truth, centres files), which a partial copy keeps.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TestFrame {
    /// The depth file.
    pub path: PathBuf,
    /// Its line in the field's files (1-based).
    pub line: usize,
}

/// The frames of `dataset`'s test split under `root`, in the order of the field's result files;
/// labels are not needed. NYU: every frame of `test/joint_data.mat` where there is one, else the
/// `test/depth_1_*.png` there by frame number (line = frame number); ICVL: the frames
/// `Testing/test_seq_{1,2}.txt` list; MSRA: the frames of subject `test_subject` (lines count
/// over all subjects in the field's order, as REN's centres file does); HANDS2017: the frames
/// `frame/BoundingBox.txt` lists.
pub fn test_frames(
    dataset: Dataset,
    root: &Path,
    test_subject: Option<usize>,
) -> Result<Vec<TestFrame>, DataError> {
    let numbered = |paths: Vec<PathBuf>| -> Vec<TestFrame> {
        paths.into_iter().enumerate().map(|(i, path)| TestFrame { path, line: i + 1 }).collect()
    };
    match dataset {
        Dataset::Nyu | Dataset::Synth => {
            let test = root.join("test");
            if test.join("joint_data.mat").is_file() {
                let dir = NyuDir::open(&test, 0)?;
                return Ok(numbered((0..dir.len()).map(|i| dir.depth_path(i)).collect()));
            }
            let entries = std::fs::read_dir(&test).map_err(|e| DataError::io(&test, e))?;
            let mut frames = Vec::new();
            for e in entries {
                let e = e.map_err(|e| DataError::io(&test, e))?;
                let name = e.file_name().to_string_lossy().into_owned();
                let number = name.strip_prefix("depth_1_").and_then(|n| n.strip_suffix(".png"));
                let n = number.and_then(|n| n.parse::<usize>().ok()).filter(|&n| n > 0);
                if let Some(n) = n.filter(|&n| depth_file_name(0, n - 1) == name) {
                    frames.push(TestFrame { path: e.path(), line: n });
                }
            }
            if frames.is_empty() {
                return Err(DataError::format(
                    &test,
                    "no depth_1_NNNNNNN.png frames (not an NYU test folder?)",
                ));
            }
            frames.sort_by_key(|f| f.line);
            Ok(frames)
        }
        Dataset::Icvl => {
            let set = icvl_test(root)?;
            Ok(numbered((0..set.len()).map(|i| set.depth_path(i)).collect()))
        }
        Dataset::Msra => {
            let all = MsraSet::open(root)?;
            let k = check_subject(root, &all, test_subject)?;
            let (_, test) = crate::msra::leave_one_subject_out(&all.frames, k);
            Ok(test
                .into_iter()
                .map(|i| TestFrame { path: all.frames[i].path.clone(), line: i + 1 })
                .collect())
        }
        Dataset::Hands2017 => {
            let images = root.join(hands2017::TEST_IMAGES);
            let names = hands2017::read_frame_list(&root.join(hands2017::TEST_FRAMES))?;
            Ok(numbered(names.iter().map(|n| images.join(n)).collect()))
        }
    }
}
