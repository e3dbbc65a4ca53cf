//! ICVL (Tang et al. 2014): 16-bit grey depth PNGs (mm, 320x240) and label text files with one
//! line per frame, `path u v d x 16` (palm; thumb, index, middle, ring, pinky root, mid, tip).

use std::fmt::Write as _;
use std::path::Path;

use handtree_core::{DepthImage, write_atomic};

use crate::error::{DataError, parse_numbers, read_text};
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
    let mut out = Vec::new();
    let mut values = Vec::with_capacity(3 * ICVL_JOINTS);
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let (image, rest) = line.trim_start().split_once(char::is_whitespace).unwrap_or((line.trim(), ""));
        values.clear();
        parse_numbers(rest, 3 * ICVL_JOINTS, path, i + 1, &mut values)?;
        let mut uvd = [[0.0; 3]; ICVL_JOINTS];
        for (j, p) in uvd.iter_mut().enumerate() {
            p.copy_from_slice(&values[3 * j..3 * j + 3]);
        }
        out.push(IcvlLabel { image: image.to_string(), uvd });
    }
    if out.is_empty() {
        return Err(DataError::format(path, "no labels"));
    }
    Ok(out)
}

/// Writes an ICVL label file atomically. Image paths must not contain whitespace.
pub fn write_labels(path: &Path, labels: &[IcvlLabel]) -> Result<(), DataError> {
    let mut text = String::new();
    for (i, l) in labels.iter().enumerate() {
        if l.image.is_empty() || l.image.contains(char::is_whitespace) {
            return Err(DataError::format(
                path,
                format!("label {}: image path {:?} cannot be written", i + 1, l.image),
            ));
        }
        text.push_str(&l.image);
        for p in &l.uvd {
            // `{}` prints the shortest representation that parses back to the same f64.
            let _ = write!(text, " {} {} {}", p[0], p[1], p[2]);
        }
        text.push('\n');
    }
    write_atomic(path, text.as_bytes()).map_err(|e| DataError::io(path, e))
}

/// Reads an ICVL depth frame (16-bit grey PNG, mm).
pub fn read_depth(path: &Path) -> Result<DepthImage, DataError> {
    read_depth_png(path, DepthPng::Gray16)
}

/// Writes an ICVL depth frame, atomically.
pub fn write_depth(path: &Path, depth: &DepthImage) -> Result<(), DataError> {
    write_depth_png(path, depth, DepthPng::Gray16)
}
