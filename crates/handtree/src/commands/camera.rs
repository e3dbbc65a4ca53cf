//! `--camera FILE`, shared by the verbs that read a user's depth frames (`predict`, `test`,
//! `live`): one resolution step from `--dataset` and `--camera` to the camera the frames are
//! cropped with and the reader they go through.

use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::Args;
use handtree_core::{CameraIntrinsics, Dataset, DepthImage};
use handtree_data::frames::read_camera_depth;
use handtree_data::{DataError, Sensor, read_depth};

/// The camera of the frames.
#[derive(Args, Debug, Clone, Default)]
pub struct CameraArg {
    /// The camera, where it is not --dataset's: a TOML file with fx, fy, cx, cy (pixels),
    /// width, height and depth_scale_mm (millimetres per raw unit of a 16-bit PNG: 1 for mm,
    /// 0.125 for 1/8 mm). With it, or without --dataset, depth PNGs are read by what they hold
    /// (16-bit grey in that unit, or 8-bit RGB in NYU's encoding) and must be its size.
    #[arg(long)]
    pub camera: Option<PathBuf>,
}

/// How frames are read and what camera describes them.
#[derive(Debug, Clone)]
pub struct FrameCamera {
    /// The sensor: intrinsics, frame size, depth unit.
    pub sensor: Sensor,
    /// What it is called in messages.
    pub name: String,
    /// `Some`: the frames are in this dataset's own format, read strictly as it is.
    dataset_format: Option<Dataset>,
}

/// The camera file's name in messages.
pub fn camera_name(path: Option<&Path>) -> String {
    match path {
        Some(p) => format!("the camera file {}", p.display()),
        None => "the default camera (NYU's Kinect; give yours with --camera)".into(),
    }
}

impl CameraArg {
    /// The camera file's sensor, if one was given (errors name the file).
    pub fn sensor(&self) -> Result<Option<Sensor>> {
        Ok(self.camera.as_deref().map(Sensor::read).transpose()?)
    }

    /// The camera and reader for frames of `dataset` (`None`: a camera's own files): the
    /// camera file where given, else the dataset's camera (NYU's Kinect without either).
    pub fn resolve(&self, dataset: Option<Dataset>) -> Result<FrameCamera> {
        Ok(match (self.sensor()?, dataset) {
            (Some(sensor), _) => {
                FrameCamera { sensor, name: camera_name(self.camera.as_deref()), dataset_format: None }
            }
            (None, Some(d)) => FrameCamera {
                sensor: Sensor::of_dataset(d),
                name: format!("{d}'s camera"),
                dataset_format: Some(d),
            },
            (None, None) => FrameCamera {
                sensor: Sensor::of_dataset(Dataset::Synth),
                name: camera_name(None),
                dataset_format: None,
            },
        })
    }
}

impl FrameCamera {
    /// The intrinsics the frames are cropped and their predictions projected with, in the
    /// networks' convention (y up, [`CameraIntrinsics::y_up`]): a camera file's positive `fy`
    /// gives the same uvd.
    pub fn camera(&self) -> CameraIntrinsics {
        self.sensor.camera().y_up()
    }

    /// Reads one frame (depth in mm).
    pub fn read(&self, path: &Path) -> Result<DepthImage, DataError> {
        match self.dataset_format {
            Some(d) => read_depth(d, path),
            None => read_camera_depth(path, &self.sensor, &self.name),
        }
    }
}
