//! NYU hand pose (Tompson et al. 2014): depth frames `depth_<kinect>_<frame:07>.png` (RGB8,
//! depth = (G << 8) | B) and labels `joint_data.mat` (`joint_uvd`, `joint_xyz`, MATLAB
//! [kinect][frame][joint][3]). The same layout holds the synthetic renderer's output, with 21
//! canonical joints instead of NYU's 36.

use std::path::{Path, PathBuf};

use handtree_core::{DepthImage, JointLayout};

use crate::error::DataError;
use crate::mat_v5::{MatArray, parse_mat, write_mat};
use crate::png_depth::{DepthPng, read_depth_png, write_depth_png};

/// The labels of a `joint_data.mat`: per kinect and frame, J joints in uvd (px, px, mm) and xyz
/// (mm, NYU's y-up camera frame).
#[derive(Debug, Clone, PartialEq)]
pub struct NyuLabels {
    kinects: usize,
    frames: usize,
    joints: usize,
    uvd: Vec<[f64; 3]>,
    xyz: Vec<[f64; 3]>,
}

impl NyuLabels {
    /// Labels from kinect-major, frame-major, joint-minor triples.
    /// Panics if the lengths disagree with the counts (a programming error).
    pub fn new(kinects: usize, frames: usize, joints: usize, uvd: Vec<[f64; 3]>, xyz: Vec<[f64; 3]>) -> Self {
        let n = kinects * frames * joints;
        assert!(uvd.len() == n && xyz.len() == n, "labels must be kinects x frames x joints");
        Self { kinects, frames, joints, uvd, xyz }
    }

    /// Number of cameras (NYU: 3; kinect 1 is the one evaluated).
    pub fn kinects(&self) -> usize {
        self.kinects
    }

    /// Frames per kinect.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Joints per frame (NYU: 36; synthetic: 21).
    pub fn joints(&self) -> usize {
        self.joints
    }

    /// The layout of the joints: NYU's 36 or the canonical 21 (synthetic folders).
    pub fn layout(&self) -> JointLayout {
        if self.joints == 36 { JointLayout::Nyu36 } else { JointLayout::Canonical21 }
    }

    fn range(&self, kinect: usize, frame: usize) -> std::ops::Range<usize> {
        let start = (kinect * self.frames + frame) * self.joints;
        start..start + self.joints
    }

    /// uvd of one frame (0-based kinect and frame).
    pub fn uvd(&self, kinect: usize, frame: usize) -> &[[f64; 3]] {
        &self.uvd[self.range(kinect, frame)]
    }

    /// xyz (mm) of one frame (0-based kinect and frame).
    pub fn xyz(&self, kinect: usize, frame: usize) -> &[[f64; 3]] {
        &self.xyz[self.range(kinect, frame)]
    }

    /// Reads `joint_data.mat` (MATLAB v5, plain or compressed).
    pub fn read(path: &Path) -> Result<Self, DataError> {
        Self::parse(&crate::error::read_file(path)?, path)
    }

    /// Parses `joint_data.mat`'s bytes; `path` names the file in errors.
    pub fn parse(bytes: &[u8], path: &Path) -> Result<Self, DataError> {
        let arrays = parse_mat(bytes, path)?;
        let find = |name: &str| {
            arrays.iter().find(|(n, _)| n == name).map(|(_, a)| a).ok_or_else(|| {
                DataError::format(path, format!("no numeric array `{name}` (not an NYU joint_data.mat?)"))
            })
        };
        let (uvd, xyz) = (find("joint_uvd")?, find("joint_xyz")?);
        let dims = match uvd.dims.as_slice() {
            &[k, n, j, 3] if k > 0 && n > 0 && j > 0 => [k, n, j],
            d => {
                return Err(DataError::format(
                    path,
                    format!("joint_uvd has dimensions {d:?}, expected [kinects frames joints 3]"),
                ));
            }
        };
        if xyz.dims != uvd.dims {
            return Err(DataError::format(
                path,
                format!("joint_xyz is {:?} but joint_uvd is {:?}", xyz.dims, uvd.dims),
            ));
        }
        let [k, n, j] = dims;
        if j != 36 && j != 21 {
            return Err(DataError::format(
                path,
                format!(
                    "joint_uvd has {j} joints per frame; NYU labels 36 (handtree's synthetic folders 21)"
                ),
            ));
        }
        let unpack = |a: &MatArray, name: &str| -> Result<Vec<[f64; 3]>, DataError> {
            let mut out = Vec::with_capacity(k * n * j);
            for ki in 0..k {
                for f in 0..n {
                    for ji in 0..j {
                        let at = |c: usize| a.data[ki + k * (f + n * (ji + j * c))];
                        let p = [at(0), at(1), at(2)];
                        if p.iter().any(|v| !v.is_finite()) {
                            return Err(DataError::format(
                                path,
                                format!(
                                    "{name}: kinect {} frame {} joint {}: not finite",
                                    ki + 1,
                                    f + 1,
                                    ji + 1
                                ),
                            ));
                        }
                        out.push(p);
                    }
                }
            }
            Ok(out)
        };
        Ok(Self::new(k, n, j, unpack(uvd, "joint_uvd")?, unpack(xyz, "joint_xyz")?))
    }

    /// Writes `joint_data.mat` (MATLAB v5, optionally compressed), atomically.
    pub fn write(&self, path: &Path, compressed: bool) -> Result<(), DataError> {
        let (k, n, j) = (self.kinects, self.frames, self.joints);
        let pack = |src: &[[f64; 3]]| {
            let mut data = vec![0.0; k * n * j * 3];
            for ki in 0..k {
                for f in 0..n {
                    for ji in 0..j {
                        let p = src[(ki * n + f) * j + ji];
                        for c in 0..3 {
                            data[ki + k * (f + n * (ji + j * c))] = p[c];
                        }
                    }
                }
            }
            MatArray { dims: vec![k, n, j, 3], data }
        };
        let (uvd, xyz) = (pack(&self.uvd), pack(&self.xyz));
        write_mat(path, &[("joint_uvd", &uvd), ("joint_xyz", &xyz)], compressed)
    }
}

/// The file name of a depth frame: kinect and frame are 0-based, the name 1-based.
pub fn depth_file_name(kinect: usize, frame: usize) -> String {
    format!("depth_{}_{:07}.png", kinect + 1, frame + 1)
}

/// Reads an NYU depth frame (640x480 RGB8 PNG).
pub fn read_depth(path: &Path) -> Result<DepthImage, DataError> {
    read_depth_png(path, DepthPng::NyuRgb8)
}

/// Writes an NYU depth frame, atomically.
pub fn write_depth(path: &Path, depth: &DepthImage) -> Result<(), DataError> {
    write_depth_png(path, depth, DepthPng::NyuRgb8)
}

/// The file of an NYU depth frame (640x480 RGB8 PNG) as [`write_depth`] writes it, for writers of many frames at once;
/// `path` names the file in errors.
pub fn depth_bytes(path: &Path, depth: &DepthImage) -> Result<Vec<u8>, DataError> {
    crate::png_depth::depth_png_bytes(path, depth, DepthPng::NyuRgb8, 1.0)
}

/// An NYU-format folder: `joint_data.mat` and the depth frames of one kinect or of all
/// (frame `i` of the view is frame `i % frames` of kinect `kinects[i / frames]`).
#[derive(Debug, Clone)]
pub struct NyuDir {
    /// The folder.
    pub dir: PathBuf,
    /// The labels of every kinect.
    pub labels: NyuLabels,
    /// The kinects in the view (0-based; NYU evaluates kinect 1, i.e. 0; the paper trains on all).
    pub kinects: Vec<usize>,
}

impl NyuDir {
    /// Opens `dir` with the frames of `kinect` (reads its `joint_data.mat`; frames are read
    /// when needed).
    pub fn open(dir: &Path, kinect: usize) -> Result<Self, DataError> {
        let labels = NyuLabels::read(&dir.join("joint_data.mat"))?;
        if kinect >= labels.kinects() {
            return Err(DataError::format(
                dir,
                format!("kinect {} requested, labels have {}", kinect + 1, labels.kinects()),
            ));
        }
        Ok(Self { dir: dir.to_path_buf(), labels, kinects: vec![kinect] })
    }

    /// Opens `dir` with the frames of every kinect its labels have, after checking that every
    /// depth file is there (a missing one is named).
    pub fn open_all_kinects(dir: &Path) -> Result<Self, DataError> {
        let mut d = Self::open(dir, 0)?;
        d.kinects = (0..d.labels.kinects()).collect();
        for i in 0..d.len() {
            let p = d.depth_path(i);
            if !p.is_file() {
                return Err(DataError::format(
                    &p,
                    format!(
                        "missing: joint_data.mat labels {} frames for each of {} kinects",
                        d.labels.frames(),
                        d.labels.kinects()
                    ),
                ));
            }
        }
        Ok(d)
    }

    /// Frames in the view.
    pub fn len(&self) -> usize {
        self.labels.frames() * self.kinects.len()
    }

    /// Whether the view has no frames.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The (kinect, frame) of view frame `i`, both 0-based.
    pub fn kinect_frame(&self, i: usize) -> (usize, usize) {
        let n = self.labels.frames();
        (self.kinects[i / n], i % n)
    }

    /// The depth file of view frame `i` (0-based).
    pub fn depth_path(&self, i: usize) -> PathBuf {
        let (k, f) = self.kinect_frame(i);
        self.dir.join(depth_file_name(k, f))
    }
}
