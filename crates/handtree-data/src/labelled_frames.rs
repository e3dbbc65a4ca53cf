//! Labelled frames a run trains and validates on, as trait objects: a dataset adds one
//! implementation of [`LabelledFrames`] here, and the training pipeline, the held-out sets and
//! the centre network's training read every dataset through it.
//!
//! A source is shared between threads; each thread takes its own [`FrameReader`] (decode
//! buffers, a renderer), so reading allocates nothing once warm.

use std::path::PathBuf;

use handtree_core::{CameraIntrinsics, DepthImage, JointMap, Joints};

use crate::error::DataError;
use crate::frames::FrameSource as _;
use crate::nyu::NyuDir;
use crate::png_depth::{DepthPng, PngScratch, decode_depth_png};
use crate::sample::{SampleError, canonical_joints};
use crate::synth::{SynthConfig, Synthesizer, TEST_STREAM_SALT};

/// Why a labelled frame could not be read or turned into a sample.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// The frame's file is unreadable or malformed (the error names the file).
    #[error(transparent)]
    Data(#[from] DataError),
    /// The frame could not become a sample.
    #[error("{frame}: {error}")]
    Sample {
        /// The frame (file, or synthetic stream and index).
        frame: String,
        /// What went wrong.
        error: SampleError,
    },
}

/// One frame as read: the depth (borrowed from the reader's buffer) and the canonical joints.
#[derive(Debug)]
pub struct LabelledFrame<'a> {
    /// Depth in mm (0 = no reading).
    pub depth: &'a DepthImage,
    /// The 21 canonical joints, camera mm.
    pub joints: Joints,
}

/// A per-thread reader of a [`LabelledFrames`] source.
pub trait FrameReader {
    /// Reads frame `index` (taken modulo the source's length when it is finite).
    fn read(&mut self, index: u64) -> Result<LabelledFrame<'_>, SourceError>;
}

/// A set or stream of labelled depth frames.
pub trait LabelledFrames: Send + Sync {
    /// Distinct frames; `None` for an endless stream.
    fn len(&self) -> Option<usize>;
    /// The camera of every frame (the labels' convention).
    fn camera(&self) -> CameraIntrinsics;
    /// What frame `index` is called in messages (a file path, or stream and index).
    fn frame_name(&self, index: u64) -> String;
    /// A reader for the calling thread.
    fn reader(&self) -> Box<dyn FrameReader + '_>;
}

/// The synthetic hands of stream `seed` (optionally the first `repeat` frames, cycled).
#[derive(Debug, Clone, PartialEq)]
pub struct SynthFrames {
    /// The distribution.
    pub config: SynthConfig,
    /// The stream's seed.
    pub seed: u64,
    /// Cycle the first `repeat` frames (0: endless).
    pub repeat: u64,
}

impl SynthFrames {
    /// The training stream of `seed` (cycling its first `repeat` frames unless 0).
    pub fn train(config: SynthConfig, seed: u64, repeat: usize) -> Self {
        Self { config, seed, repeat: repeat as u64 }
    }

    /// The fixed held-out stream of `seed`: the frames `handtree synth --seed seed` writes to
    /// `test/`, never coinciding with a training frame.
    pub fn test(config: SynthConfig, seed: u64) -> Self {
        Self { config, seed: seed ^ TEST_STREAM_SALT, repeat: 0 }
    }
}

struct SynthReader<'a> {
    source: &'a SynthFrames,
    synth: Synthesizer,
}

impl FrameReader for SynthReader<'_> {
    fn read(&mut self, index: u64) -> Result<LabelledFrame<'_>, SourceError> {
        let index = if self.source.repeat > 0 { index % self.source.repeat } else { index };
        let s = self.synth.generate(self.source.seed, index);
        Ok(LabelledFrame { depth: self.synth.depth(), joints: s.joints })
    }
}

impl LabelledFrames for SynthFrames {
    fn len(&self) -> Option<usize> {
        (self.repeat > 0).then_some(self.repeat as usize)
    }
    fn camera(&self) -> CameraIntrinsics {
        self.config.camera
    }
    fn frame_name(&self, index: u64) -> String {
        format!("synthetic stream {:#x}, frame {index}", self.seed)
    }
    fn reader(&self) -> Box<dyn FrameReader + '_> {
        Box::new(SynthReader { source: self, synth: Synthesizer::new(self.config.clone()) })
    }
}

/// The frames of an NYU-format folder (kinect 1), cycled.
#[derive(Debug, Clone)]
pub struct NyuFrames {
    /// The folder.
    pub dir: NyuDir,
}

struct NyuReader<'a> {
    dir: &'a NyuDir,
    layout: JointMap,
    scratch: PngScratch,
    depth: DepthImage,
}

impl FrameReader for NyuReader<'_> {
    fn read(&mut self, index: u64) -> Result<LabelledFrame<'_>, SourceError> {
        let i = (index % self.dir.len().max(1) as u64) as usize;
        let path: PathBuf = self.dir.depth_path(i);
        let bytes = crate::error::read_file(&path)?;
        decode_depth_png(&bytes, DepthPng::NyuRgb8, &path, &mut self.depth, &mut self.scratch)?;
        let joints = canonical_joints(&self.layout, &self.dir.joints(i))
            .map_err(|error| SourceError::Sample { frame: path.display().to_string(), error })?;
        Ok(LabelledFrame { depth: &self.depth, joints })
    }
}

impl LabelledFrames for NyuFrames {
    fn len(&self) -> Option<usize> {
        Some(self.dir.len())
    }
    fn camera(&self) -> CameraIntrinsics {
        self.dir.camera()
    }
    fn frame_name(&self, index: u64) -> String {
        self.dir.depth_path((index % self.dir.len().max(1) as u64) as usize).display().to_string()
    }
    fn reader(&self) -> Box<dyn FrameReader + '_> {
        Box::new(NyuReader {
            dir: &self.dir,
            layout: self.dir.layout(),
            scratch: PngScratch::default(),
            depth: DepthImage::zeros(0, 0),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_finite_synthetic_set_cycles_and_the_test_stream_differs() {
        let train = SynthFrames::train(SynthConfig::default(), 3, 2);
        let test = SynthFrames::test(SynthConfig::default(), 3);
        assert_eq!(train.len(), Some(2));
        assert_eq!(test.len(), None);
        let mut r = train.reader();
        let a = r.read(0).unwrap().joints;
        assert_eq!(r.read(2).unwrap().joints, a);
        assert_ne!(r.read(1).unwrap().joints, a);
        assert_ne!(test.reader().read(0).unwrap().joints, a);
    }
}
