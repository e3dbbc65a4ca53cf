//! HANDS2017 (Yuan et al., the Hand Pose Estimation challenge on BigHand2.2M's frames) as the
//! challenge distributes it:
//!
//! - `training/Training_Annotation.txt`: one line per frame, the image name and then 21 joints
//!   in xyz mm (camera frame, y down), tab separated: the wrist, the five MCPs (thumb first),
//!   then PIP, DIP and TIP of thumb, index, middle, ring and pinky;
//! - `training/images/image_D00000001.png` ...: 16-bit grey depth PNGs in mm, 640x480, from an
//!   Intel RealSense SR300 (`CameraIntrinsics::HANDS2017`);
//! - `frame/BoundingBox.txt` and `frame/images/`: the test frames, one line per frame with the
//!   image name first (the rest of the line, the hand's box, is not read); their labels are not
//!   distributed.
//!
//! Where a labelled test split is needed (validation, `handtree eval`), `frame/Test_Annotation.txt`
//! in the training file's format is used when present (as `handtree synth --layout hands2017`
//! writes it); otherwise the last [`HELD_OUT_FRACTION`] of the training lines are held out
//! and left out of training.

use std::path::{Path, PathBuf};

use handtree_core::{CameraIntrinsics, DepthImage, JointLayout};

use crate::error::{DataError, read_text};
use crate::frames::FrameSource;
use crate::label_lines::{self, LabelLine};
use crate::png_depth::{DepthPng, PngScratch, read_depth_png};

/// Joints per HANDS2017 label.
pub const HANDS2017_JOINTS: usize = 21;

/// The training labels, relative to the dataset root.
pub const TRAINING_ANNOTATION: &str = "training/Training_Annotation.txt";
/// The training frames' folder, relative to the dataset root.
pub const TRAINING_IMAGES: &str = "training/images";
/// The test frames' list (image name first on each line), relative to the dataset root.
pub const TEST_FRAMES: &str = "frame/BoundingBox.txt";
/// The test frames' folder, relative to the dataset root.
pub const TEST_IMAGES: &str = "frame/images";
/// The test frames' labels where a copy has them, relative to the dataset root.
pub const TEST_ANNOTATION: &str = "frame/Test_Annotation.txt";

/// The share of the training lines held out (the last ones) when there are no test labels.
pub const HELD_OUT_FRACTION: f64 = 0.05;

/// The name of frame `i` (0-based) as the challenge numbers them: `image_D00000001.png`, ...
pub fn image_name(i: usize) -> String {
    format!("image_D{:08}.png", i + 1)
}

/// Reads an annotation file (`Training_Annotation.txt`, `Test_Annotation.txt`).
pub fn read_annotation(path: &Path) -> Result<Vec<LabelLine<HANDS2017_JOINTS>>, DataError> {
    label_lines::parse(&read_text(path)?, path)
}

/// Writes an annotation file atomically, tab separated as the challenge's.
pub fn write_annotation(path: &Path, labels: &[LabelLine<HANDS2017_JOINTS>]) -> Result<(), DataError> {
    label_lines::write(path, labels.iter().map(|(name, xyz)| (name.as_str(), xyz)), '\t')
}

/// Reads the test frames' names from `BoundingBox.txt` (the first field of each line).
pub fn read_frame_list(path: &Path) -> Result<Vec<String>, DataError> {
    parse_frame_list(&read_text(path)?, path)
}

/// Parses `BoundingBox.txt`'s text (`path` names it in errors).
pub fn parse_frame_list(text: &str, path: &Path) -> Result<Vec<String>, DataError> {
    let names: Vec<String> =
        text.lines().filter_map(|l| l.split_whitespace().next()).map(str::to_string).collect();
    if names.is_empty() {
        return Err(DataError::format(path, "lists no frames"));
    }
    Ok(names)
}

/// Writes `BoundingBox.txt`: per frame its name and the hand's box in pixels (left, top, right,
/// bottom), tab separated.
pub fn write_frame_list(path: &Path, frames: &[(String, [f64; 4])]) -> Result<(), DataError> {
    let text: String = frames
        .iter()
        .map(|(n, b)| format!("{n}\t{:.0}\t{:.0}\t{:.0}\t{:.0}\n", b[0], b[1], b[2], b[3]))
        .collect();
    handtree_core::write_atomic(path, text.as_bytes()).map_err(|e| DataError::io(path, e))
}

/// Reads a HANDS2017 depth frame (16-bit grey PNG, mm).
pub fn read_depth(path: &Path) -> Result<DepthImage, DataError> {
    read_depth_png(path, DepthPng::Gray16)
}

/// The file of a HANDS2017 depth frame (16-bit grey PNG, mm), for writers of many frames at
/// once; `path` names the file in errors.
pub fn depth_bytes(path: &Path, depth: &DepthImage) -> Result<Vec<u8>, DataError> {
    crate::png_depth::depth_png_bytes(path, depth, DepthPng::Gray16, 1.0)
}

/// Labelled HANDS2017 frames: an annotation file's lines with the folder their images are in.
#[derive(Debug, Clone)]
pub struct Hands2017Set {
    /// The folder of the images the labels name.
    pub images: PathBuf,
    /// The labels, one per frame (xyz mm, y down).
    pub labels: Vec<LabelLine<HANDS2017_JOINTS>>,
}

impl Hands2017Set {
    /// Reads `annotation`; images are read when needed.
    pub fn open(annotation: &Path, images: &Path) -> Result<Self, DataError> {
        Ok(Self { images: images.to_path_buf(), labels: read_annotation(annotation)? })
    }

    /// Splits off the last `fraction` of the frames (at least one, and one left): (kept, held out).
    pub fn split_tail(mut self, fraction: f64) -> Result<(Self, Self), DataError> {
        let n = self.labels.len();
        if n < 2 {
            return Err(DataError::format(
                &self.images,
                "one labelled frame cannot be split into training and test",
            ));
        }
        let held = ((n as f64 * fraction).ceil() as usize).clamp(1, n - 1);
        let tail = self.labels.split_off(n - held);
        let images = self.images.clone();
        Ok((self, Self { images, labels: tail }))
    }
}

impl FrameSource for Hands2017Set {
    fn len(&self) -> usize {
        self.labels.len()
    }
    fn camera(&self) -> CameraIntrinsics {
        CameraIntrinsics::HANDS2017
    }
    fn layout(&self) -> JointLayout {
        JointLayout::Hands21
    }
    fn joints_into(&self, i: usize, out: &mut Vec<[f64; 3]>) {
        out.clear();
        out.extend_from_slice(&self.labels[i].1);
    }
    fn depth_path(&self, i: usize) -> PathBuf {
        self.images.join(&self.labels[i].0)
    }
    fn read_depth(&self, i: usize) -> Result<DepthImage, DataError> {
        read_depth(&self.depth_path(i))
    }
    fn read_depth_into(
        &self,
        i: usize,
        out: &mut DepthImage,
        scratch: &mut PngScratch,
    ) -> Result<(), DataError> {
        crate::png_depth::read_depth_png_into(&self.depth_path(i), DepthPng::Gray16, out, scratch)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn annotations_round_trip_and_bad_lines_name_the_line() {
        let dir = std::env::temp_dir().join(format!("handtree-hands2017-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("Training_Annotation.txt");
        let xyz: [[f64; 3]; 21] =
            std::array::from_fn(|j| [j as f64 - 10.5, 2.25 * j as f64, 400.0 + j as f64]);
        let labels = vec![(image_name(0), xyz), (image_name(1), xyz)];
        write_annotation(&path, &labels).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.starts_with("image_D00000001.png\t-10.5\t0\t400\t"), "{text}");
        assert_eq!(read_annotation(&path).unwrap(), labels);
        // A line one value short: the file and the line are named.
        let mut lines: Vec<&str> = text.lines().collect();
        let short = lines[1].rsplit_once('\t').unwrap().0.to_string();
        lines[1] = &short;
        std::fs::write(&path, lines.join("\n")).unwrap();
        let err = read_annotation(&path).unwrap_err().to_string();
        assert!(
            err.contains("Training_Annotation.txt:2") && err.contains("expected 63 values, found 62"),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_tail_is_held_out() {
        let labels: Vec<_> = (0..40).map(|i| (image_name(i), [[0.0; 3]; 21])).collect();
        let set = Hands2017Set { images: PathBuf::from("x"), labels };
        let (train, test) = set.split_tail(HELD_OUT_FRACTION).unwrap();
        assert_eq!((train.len(), test.len()), (38, 2));
        assert_eq!(test.labels[0].0, "image_D00000039.png");
    }
}
