//! Hand centres files, one line per frame as in `data/*/centers`: `u v d` (px, px, mm)
//! like REN's, or `x y z` (mm) like V2V-PoseNet's refined centres. A line reading `invalid`
//! (V2V's marker for frames without a centre) gives `None`.

use std::path::Path;

use handtree_core::CameraIntrinsics;

use crate::error::{DataError, parse_numbers, read_text};

/// The coordinates of a centres file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CentreFormat {
    /// u v d (pixels, pixels, mm).
    Uvd,
    /// x y z (mm, in the camera convention of the dataset's labels).
    Xyz,
}

/// Reads a centres file; every centre is returned in camera mm (uvd converted with `camera`).
pub fn read_centres(
    path: &Path,
    format: CentreFormat,
    camera: &CameraIntrinsics,
) -> Result<Vec<Option<[f64; 3]>>, DataError> {
    parse_centres(&read_text(path)?, path, format, camera)
}

/// Parses a centres file's text (`path` names it in errors): one `a b c` line per frame, or
/// `invalid` for a frame without a centre.
pub fn parse_centres(
    text: &str,
    path: &Path,
    format: CentreFormat,
    camera: &CameraIntrinsics,
) -> Result<Vec<Option<[f64; 3]>>, DataError> {
    let mut out = Vec::new();
    let mut v = Vec::with_capacity(3);
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        if line.trim() == "invalid" {
            out.push(None);
            continue;
        }
        v.clear();
        parse_numbers(line, 3, path, i + 1, &mut v)?;
        let p = [v[0], v[1], v[2]];
        out.push(Some(match format {
            CentreFormat::Uvd => camera.uvd_to_xyz(p),
            CentreFormat::Xyz => p,
        }));
    }
    if out.is_empty() {
        return Err(DataError::format(path, "no centres"));
    }
    Ok(out)
}
