//! Dataset views: a dataset's labels are held in memory (they are small), its depth frames are
//! read only when asked for, and batches of frames are read in parallel.

use std::path::{Path, PathBuf};

use handtree_core::{CameraIntrinsics, Dataset, DepthImage, JointLayout};
use rayon::prelude::*;

use crate::error::DataError;
use crate::icvl::{self, IcvlLabel};
use crate::msra::{self, MsraFrame};
use crate::nyu::{self, NyuDir};
use crate::png_depth::{DepthPng, PngScratch, decode_depth_png};

/// One labelled frame: the depth image, its camera and its joints.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// The depth file it came from.
    pub path: PathBuf,
    /// Depth in mm (0 = no reading).
    pub depth: DepthImage,
    /// The camera, in the convention of the joints.
    pub camera: CameraIntrinsics,
    /// Labelled joints in camera mm, in `layout` order.
    pub joints: Vec<[f64; 3]>,
    /// The joint layout of `joints`.
    pub layout: JointLayout,
}

/// A dataset whose frames are read on demand. Implementations are cheap to share between threads.
pub trait FrameSource: Sync {
    /// Number of frames.
    fn len(&self) -> usize;
    /// Whether there are no frames.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The camera of every frame.
    fn camera(&self) -> CameraIntrinsics;
    /// The joint layout of the labels.
    fn layout(&self) -> JointLayout;
    /// The labelled joints of frame `i` in camera mm (no image is read), into `out` (cleared
    /// first; its buffer is reused, so a reader allocates nothing per frame).
    fn joints_into(&self, i: usize, out: &mut Vec<[f64; 3]>);
    /// The labelled joints of frame `i` in camera mm, in a new vector.
    fn joints(&self, i: usize) -> Vec<[f64; 3]> {
        let mut out = Vec::new();
        self.joints_into(i, &mut out);
        out
    }
    /// The depth file of frame `i`.
    fn depth_path(&self, i: usize) -> PathBuf;
    /// Reads the depth image of frame `i`.
    fn read_depth(&self, i: usize) -> Result<DepthImage, DataError>;

    /// Reads the depth image of frame `i` into `out`, reusing its buffer and `scratch` where
    /// the format allows (NYU's PNGs): what the training readers call.
    fn read_depth_into(
        &self,
        i: usize,
        out: &mut DepthImage,
        scratch: &mut PngScratch,
    ) -> Result<(), DataError> {
        let _ = scratch;
        *out = self.read_depth(i)?;
        Ok(())
    }

    /// Reads frame `i` whole.
    fn load(&self, i: usize) -> Result<Frame, DataError> {
        Ok(Frame {
            path: self.depth_path(i),
            depth: self.read_depth(i)?,
            camera: self.camera(),
            joints: self.joints(i),
            layout: self.layout(),
        })
    }

    /// Reads frames `indices` in parallel, in order.
    fn load_many(&self, indices: &[usize]) -> Vec<Result<Frame, DataError>> {
        indices.par_iter().map(|&i| self.load(i)).collect()
    }
}

impl FrameSource for NyuDir {
    fn len(&self) -> usize {
        NyuDir::len(self)
    }
    fn camera(&self) -> CameraIntrinsics {
        Dataset::Nyu.camera()
    }
    fn layout(&self) -> JointLayout {
        self.labels.layout()
    }
    fn joints_into(&self, i: usize, out: &mut Vec<[f64; 3]>) {
        let (k, f) = self.kinect_frame(i);
        out.clear();
        out.extend_from_slice(self.labels.xyz(k, f));
    }
    fn depth_path(&self, i: usize) -> PathBuf {
        NyuDir::depth_path(self, i)
    }
    fn read_depth(&self, i: usize) -> Result<DepthImage, DataError> {
        nyu::read_depth(&self.depth_path(i))
    }
    fn read_depth_into(
        &self,
        i: usize,
        out: &mut DepthImage,
        scratch: &mut PngScratch,
    ) -> Result<(), DataError> {
        crate::png_depth::read_depth_png_into(&self.depth_path(i), DepthPng::NyuRgb8, out, scratch)
    }
}

/// An ICVL label file with its depth folder.
#[derive(Debug, Clone)]
pub struct IcvlSet {
    /// The folder the label file's image paths are relative to.
    pub depth_root: PathBuf,
    /// The labels, one per frame.
    pub labels: Vec<IcvlLabel>,
}

impl IcvlSet {
    /// Reads the label file; images are read when needed.
    pub fn open(labels: &Path, depth_root: &Path) -> Result<Self, DataError> {
        Ok(Self { depth_root: depth_root.to_path_buf(), labels: icvl::read_labels(labels)? })
    }
}

impl FrameSource for IcvlSet {
    fn len(&self) -> usize {
        self.labels.len()
    }
    fn camera(&self) -> CameraIntrinsics {
        Dataset::Icvl.camera()
    }
    fn layout(&self) -> JointLayout {
        JointLayout::Icvl16
    }
    fn joints_into(&self, i: usize, out: &mut Vec<[f64; 3]>) {
        let cam = self.camera();
        out.clear();
        out.extend(self.labels[i].uvd.iter().map(|&p| cam.uvd_to_xyz(p)));
    }
    fn depth_path(&self, i: usize) -> PathBuf {
        self.depth_root.join(&self.labels[i].image)
    }
    fn read_depth(&self, i: usize) -> Result<DepthImage, DataError> {
        icvl::read_depth(&self.depth_path(i))
    }
}

/// The MSRA 2015 tree (or a subset of it, e.g. one leave-one-subject-out fold).
#[derive(Debug, Clone)]
pub struct MsraSet {
    /// The frames, in the field's order.
    pub frames: Vec<MsraFrame>,
}

impl MsraSet {
    /// Walks the tree under `root` (see [`msra::walk`]).
    pub fn open(root: &Path) -> Result<Self, DataError> {
        Ok(Self { frames: msra::walk(root)? })
    }

    /// The (train, test) sets of the fold whose test subject is `subject`.
    pub fn fold(&self, subject: usize) -> (MsraSet, MsraSet) {
        let (train, test) = msra::leave_one_subject_out(&self.frames, subject);
        let pick =
            |idx: Vec<usize>| MsraSet { frames: idx.into_iter().map(|i| self.frames[i].clone()).collect() };
        (pick(train), pick(test))
    }
}

impl FrameSource for MsraSet {
    fn len(&self) -> usize {
        self.frames.len()
    }
    fn camera(&self) -> CameraIntrinsics {
        Dataset::Msra.camera()
    }
    fn layout(&self) -> JointLayout {
        JointLayout::Msra21
    }
    fn joints_into(&self, i: usize, out: &mut Vec<[f64; 3]>) {
        out.clear();
        out.extend_from_slice(&self.frames[i].joints);
    }
    fn depth_path(&self, i: usize) -> PathBuf {
        self.frames[i].path.clone()
    }
    fn read_depth(&self, i: usize) -> Result<DepthImage, DataError> {
        msra::read_bin(&self.frames[i].path)
    }
}

/// Reads a depth frame as a camera's software wrote it, by what the file is: a PNG of 16-bit
/// grey (raw units, times `sensor.depth_scale_mm`) or of 8-bit RGB in NYU's encoding (mm), or
/// MSRA's `.bin` (mm). The frame must be the camera's size; `camera` names the camera in that
/// error (a camera file's path, or "nyu's camera").
pub fn read_camera_depth(path: &Path, sensor: &crate::Sensor, camera: &str) -> Result<DepthImage, DataError> {
    let depth = if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("bin")) {
        msra::read_bin(path)?
    } else {
        let bytes = crate::error::read_file(path)?;
        let kind = DepthPng::of_png(&bytes, path)?;
        let mut depth = DepthImage::zeros(0, 0);
        decode_depth_png(&bytes, kind, path, &mut depth, &mut PngScratch::default())?;
        if kind == DepthPng::Gray16 && sensor.depth_scale_mm != 1.0 {
            let scale = sensor.depth_scale_mm as f32;
            depth.pixels_mut().iter_mut().for_each(|d| *d *= scale);
        }
        depth
    };
    if (depth.width(), depth.height()) != (sensor.width, sensor.height) {
        return Err(DataError::format(
            path,
            format!(
                "the frame is {}x{}, {camera} describes {}x{} frames",
                depth.width(),
                depth.height(),
                sensor.width,
                sensor.height
            ),
        ));
    }
    Ok(depth)
}

/// Reads one depth frame in `dataset`'s file format (NYU and synthetic PNG, ICVL 16-bit PNG, MSRA `.bin`).
pub fn read_depth(dataset: Dataset, path: &Path) -> Result<DepthImage, DataError> {
    match dataset {
        Dataset::Nyu | Dataset::Synth => nyu::read_depth(path),
        Dataset::Icvl => icvl::read_depth(path),
        Dataset::Msra => msra::read_bin(path),
        Dataset::Hands2017 => crate::hands2017::read_depth(path),
    }
}
