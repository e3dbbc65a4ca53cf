//! MSRA 2015 (Sun et al.): per subject `P0`..`P8` and gesture folder, `NNNNNN_depth.bin` frames
//! (6 little-endian i32: width, height, left, top, right, bottom; then f32 depths in mm of the box
//! [left, right) x [top, bottom), row-major) and `joint.txt` (first line N, then N lines of 21 x
//! (x y z) mm with z stored negative; wrist, index, middle, ring, little, thumb x MCP..TIP).
//! The protocol is leave-one-subject-out over the 9 subjects.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use handtree_core::{DepthImage, write_atomic};

use crate::error::{DataError, parse_numbers, read_file, read_text};

/// Joints per MSRA label.
pub const MSRA_JOINTS: usize = 21;
/// Subjects of MSRA 2015.
pub const SUBJECTS: usize = 9;
/// The 17 gesture folders of each subject, in the field's order.
pub const GESTURES: [&str; 17] =
    ["1", "2", "3", "4", "5", "6", "7", "8", "9", "I", "IP", "L", "MP", "RP", "T", "TIP", "Y"];

/// The largest image side accepted in a `.bin` header.
const MAX_SIDE: i32 = 4096;

/// Parses a `.bin` depth frame's bytes; `path` names the file in errors.
pub fn parse_bin(bytes: &[u8], path: &Path) -> Result<DepthImage, DataError> {
    if bytes.len() < 24 {
        return Err(DataError::format(
            path,
            format!("truncated: {} bytes, the header alone needs 24", bytes.len()),
        ));
    }
    let h: Vec<i32> =
        bytes[..24].chunks_exact(4).map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    let (width, height, left, top, right, bottom) = (h[0], h[1], h[2], h[3], h[4], h[5]);
    if !(1..=MAX_SIDE).contains(&width) || !(1..=MAX_SIDE).contains(&height) {
        return Err(DataError::format(path, format!("image size {width}x{height} in the header is invalid")));
    }
    if !(0 <= left && left < right && right <= width && 0 <= top && top < bottom && bottom <= height) {
        return Err(DataError::format(
            path,
            format!(
                "box left {left} top {top} right {right} bottom {bottom} is empty or outside the {width}x{height} image"
            ),
        ));
    }
    let (bw, bh) = ((right - left) as usize, (bottom - top) as usize);
    let expected = 24 + 4 * bw * bh;
    if bytes.len() != expected {
        return Err(DataError::format(
            path,
            format!("header promises a {bw}x{bh} box ({expected} bytes), the file has {} bytes", bytes.len()),
        ));
    }
    let mut img = DepthImage::zeros(width as usize, height as usize);
    let w = width as usize;
    for (k, c) in bytes[24..].chunks_exact(4).enumerate() {
        let d = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
        if !(d.is_finite() && d >= 0.0) {
            return Err(DataError::format(path, format!("box pixel {k}: depth {d} is not a distance")));
        }
        let (u, v) = (left as usize + k % bw, top as usize + k / bw);
        img.pixels_mut()[v * w + u] = d;
    }
    Ok(img)
}

/// Reads a `.bin` depth frame.
pub fn read_bin(path: &Path) -> Result<DepthImage, DataError> {
    parse_bin(&read_file(path)?, path)
}

/// The bytes of a `.bin` frame: the box is the bounding box of the readings (one pixel at the
/// origin for an image without readings, since MSRA boxes are never empty).
pub fn bin_bytes(depth: &DepthImage) -> Vec<u8> {
    let (w, h) = (depth.width(), depth.height());
    let (mut l, mut t, mut r, mut b) = (w, h, 0, 0);
    for v in 0..h {
        for (u, &d) in depth.row(v).iter().enumerate() {
            if d > 0.0 {
                (l, t, r, b) = (l.min(u), t.min(v), r.max(u + 1), b.max(v + 1));
            }
        }
    }
    if r == 0 {
        (l, t, r, b) = (0, 0, 1, 1);
    }
    let mut out = Vec::with_capacity(24 + 4 * (r - l) * (b - t));
    for x in [w, h, l, t, r, b] {
        out.extend_from_slice(&(x as i32).to_le_bytes());
    }
    for v in t..b {
        for &d in &depth.row(v)[l..r] {
            out.extend_from_slice(&d.to_le_bytes());
        }
    }
    out
}

/// Writes a `.bin` depth frame atomically.
pub fn write_bin(path: &Path, depth: &DepthImage) -> Result<(), DataError> {
    write_atomic(path, &bin_bytes(depth)).map_err(|e| DataError::io(path, e))
}

/// Reads a `joint.txt`: per frame 21 joints in camera mm, z made positive (y stays up).
pub fn read_joints(path: &Path) -> Result<Vec<[[f64; 3]; MSRA_JOINTS]>, DataError> {
    parse_joints(&read_text(path)?, path)
}

/// Parses `joint.txt` text (see [`read_joints`]); `path` names the file in errors.
pub fn parse_joints(text: &str, path: &Path) -> Result<Vec<[[f64; 3]; MSRA_JOINTS]>, DataError> {
    let mut lines = text.lines().enumerate();
    let (_, first) = lines.next().ok_or_else(|| DataError::format(path, "empty file"))?;
    let n: usize = first.trim().parse().map_err(|_| {
        DataError::line(path, 1, format!("expected the frame count, found {:?}", first.trim()))
    })?;
    let mut out = Vec::with_capacity(n.min(1 << 20));
    let mut values = Vec::with_capacity(3 * MSRA_JOINTS);
    for (i, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        if out.len() == n {
            return Err(DataError::line(
                path,
                i + 1,
                format!("more frames than the {n} announced on line 1"),
            ));
        }
        values.clear();
        parse_numbers(line, 3 * MSRA_JOINTS, path, i + 1, &mut values)?;
        let mut frame = [[0.0; 3]; MSRA_JOINTS];
        for (j, p) in frame.iter_mut().enumerate() {
            *p = [values[3 * j], values[3 * j + 1], -values[3 * j + 2]];
        }
        out.push(frame);
    }
    if out.len() != n {
        return Err(DataError::format(
            path,
            format!("line 1 announces {n} frames, the file has {}", out.len()),
        ));
    }
    Ok(out)
}

/// Writes a `joint.txt` atomically (z stored negative, as MSRA does).
pub fn write_joints(path: &Path, frames: &[[[f64; 3]; MSRA_JOINTS]]) -> Result<(), DataError> {
    let mut text = format!("{}\n", frames.len());
    for f in frames {
        for (j, p) in f.iter().enumerate() {
            let sep = if j == 0 { "" } else { " " };
            let _ = write!(text, "{sep}{} {} {}", p[0], p[1], -p[2]);
        }
        text.push('\n');
    }
    write_atomic(path, text.as_bytes()).map_err(|e| DataError::io(path, e))
}

/// One frame of the MSRA tree.
#[derive(Debug, Clone, PartialEq)]
pub struct MsraFrame {
    /// Subject 0..8 (folder `P<subject>`).
    pub subject: usize,
    /// Gesture folder name.
    pub gesture: &'static str,
    /// Frame number within the gesture.
    pub index: usize,
    /// The depth file.
    pub path: PathBuf,
    /// Joints in camera mm (z positive, y up).
    pub joints: [[f64; 3]; MSRA_JOINTS],
}

/// The file name of frame `index` of a gesture folder.
pub fn bin_file_name(index: usize) -> String {
    format!("{index:06}_depth.bin")
}

/// Walks `root/P0..P8/<gesture>/joint.txt` in the field's order (subjects, then gestures as in
/// [`GESTURES`]); missing subjects or gestures are skipped, malformed label files are errors.
pub fn walk(root: &Path) -> Result<Vec<MsraFrame>, DataError> {
    let mut out = Vec::new();
    for subject in 0..SUBJECTS {
        for gesture in GESTURES {
            let dir = root.join(format!("P{subject}")).join(gesture);
            let labels = dir.join("joint.txt");
            if !labels.is_file() {
                continue;
            }
            for (index, joints) in read_joints(&labels)?.into_iter().enumerate() {
                out.push(MsraFrame { subject, gesture, index, path: dir.join(bin_file_name(index)), joints });
            }
        }
    }
    if out.is_empty() {
        return Err(DataError::format(root, "no P<n>/<gesture>/joint.txt found (not an MSRA 2015 folder?)"));
    }
    Ok(out)
}

/// The leave-one-subject-out split: indices into `frames` of the training subjects and of the
/// test subject `test_subject`.
pub fn leave_one_subject_out(frames: &[MsraFrame], test_subject: usize) -> (Vec<usize>, Vec<usize>) {
    (0..frames.len()).partition(|&i| frames[i].subject != test_subject)
}
