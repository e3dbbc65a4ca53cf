//! Datasets on disk: readers and writers of NYU, ICVL, MSRA 2015 and HANDS2017 (depth frames, labels),
//! centres files, lazy dataset views that read frames on demand and in parallel, and the
//! procedural synthetic hands.
//! Every error names the file, and the line where one applies.
#![deny(missing_docs)]

pub mod augment;
pub mod centres;
pub mod dataset_root;
pub mod depth_source;
pub mod error;
pub mod frames;
pub mod hands2017;
pub mod icvl;
pub mod kinect;
pub mod label_lines;
pub mod labelled_frames;
pub mod mat_v5;
pub mod msra;
pub mod nyu;
pub mod oni;
pub mod overrides;
pub mod png_depth;
#[cfg(feature = "realsense")]
pub mod realsense;
pub mod sample;
pub mod synth;

pub use centres::{CentreFormat, read_centres};
pub use dataset_root::{Split, Splits, TestFrame, open_splits, test_frames};
pub use depth_source::{DepthFrame, DepthSource, Next, ReplaySource, Sensor};
pub use error::DataError;
pub use frames::{Frame, FrameSource, IcvlSet, MsraSet, read_depth};
pub use labelled_frames::{
    DatasetFrames, FrameReader, LabelledFrame, LabelledFrames, MAX_SKIPPED_IN_A_ROW, NeededPixels,
    SkippedFrames, SourceError, SynthFrames, UnreadableFrames,
};
pub use nyu::{NyuDir, NyuLabels};
pub use png_depth::{DepthPng, PngScratch, decode_depth_png, read_depth_png, write_depth_png};
pub use sample::{CentreErrorStats, CentreSource, CentreStrategy, Sample, SampleError};
pub use synth::{SensorModel, SynthConfig, SynthSample, SynthSet, Synthesizer};
