//! ICVL (Tang et al. 2014): 16-bit grey depth PNGs (mm, 320x240) and label text files with one
//! line per frame, `path u v d x 16` (palm; thumb, index, middle, ring, pinky root, mid, tip).

use std::path::Path;

use handtree_core::DepthImage;

use crate::error::{DataError, read_text};
use crate::label_lines;
use crate::png_depth::{DepthPng, read_depth_png, write_depth_png};

/// Joints per ICVL label.
pub const ICVL_JOINTS: usize = 16;

/// One label line: the image path (relative to the dataset's depth folder) and 16 joints uvd.
#[derive(Debug, Clone, PartialEq)]
pub struct IcvlLabel {
    /// Image path as written in the label file.
    pub image: String,
    /// Joints (u px, v px, d mm).
    pub uvd: [[f64; 3]; ICVL_JOINTS],
}

/// Reads an ICVL label file.
pub fn read_labels(path: &Path) -> Result<Vec<IcvlLabel>, DataError> {
    parse_labels(&read_text(path)?, path)
}

/// Parses ICVL label text; `path` names the file in errors.
pub fn parse_labels(text: &str, path: &Path) -> Result<Vec<IcvlLabel>, DataError> {
    Ok(label_lines::parse::<ICVL_JOINTS>(text, path)?
        .into_iter()
        .map(|(image, uvd)| IcvlLabel { image, uvd })
        .collect())
}

/// Writes an ICVL label file atomically. Image paths must not contain whitespace.
pub fn write_labels(path: &Path, labels: &[IcvlLabel]) -> Result<(), DataError> {
    label_lines::write(path, labels.iter().map(|l| (l.image.as_str(), &l.uvd)), ' ')
}

/// Reads an ICVL depth frame (16-bit grey PNG, mm).
pub fn read_depth(path: &Path) -> Result<DepthImage, DataError> {
    read_depth_png(path, DepthPng::Gray16)
}

/// Writes an ICVL depth frame, atomically.
pub fn write_depth(path: &Path, depth: &DepthImage) -> Result<(), DataError> {
    write_depth_png(path, depth, DepthPng::Gray16)
}

/// The file of an ICVL depth frame as [`write_depth`] writes it, for writers of many frames at once;
/// `path` names the file in errors.
pub fn depth_bytes(path: &Path, depth: &DepthImage) -> Result<Vec<u8>, DataError> {
    crate::png_depth::depth_png_bytes(path, depth, DepthPng::Gray16, 1.0)
}
