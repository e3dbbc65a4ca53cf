//! Labelled frames a run trains and validates on, as trait objects: a dataset adds one
//! implementation of [`LabelledFrames`] here, and the training pipeline, the held-out sets and
//! the centre network's training read every dataset through it.
//!
//! A source is shared between threads; each thread takes its own [`FrameReader`] (decode
//! buffers, a renderer), so reading allocates nothing once warm.

use std::sync::Arc;

use handtree_core::{CameraIntrinsics, DepthImage, JointLayout, PixelBox, remove_redundant};

use crate::error::DataError;
use crate::frames::FrameSource;
use crate::png_depth::PngScratch;
use crate::sample::SampleError;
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
    /// The labels lack joints the run's layout needs.
    #[error("{source_name}: labels in {labels} cannot give the joints of {wanted}")]
    Layout {
        /// The data (a folder or a stream).
        source_name: String,
        /// The labels' layout.
        labels: JointLayout,
        /// The layout asked for.
        wanted: JointLayout,
    },
    /// The data has no frames.
    #[error("{0}: no frames")]
    Empty(String),
}

/// One frame as read: the depth and the labels (in the source's [`LabelledFrames::layout`]),
/// both borrowed from the reader's buffers.
#[derive(Debug)]
pub struct LabelledFrame<'a> {
    /// Depth in mm (0 = no reading).
    pub depth: &'a DepthImage,
    /// The joints, camera mm.
    pub joints: &'a [[f64; 3]],
}

/// What reading a training set does with a frame whose file cannot be read (truncated,
/// corrupt, gone since the run started). One list: [`UnreadableFrames::ALL`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UnreadableFrames {
    /// The run stops with an error naming the frame (exit 2); it resumes once the file is
    /// restored. The default: a dataset is not silently changed.
    #[default]
    Stop,
    /// The next readable frame of the set takes its place, and the frame is counted and named
    /// ([`LabelledFrames::skipped`]); at most [`MAX_SKIPPED_IN_A_ROW`] in a row.
    Skip,
}

impl UnreadableFrames {
    /// Every policy, in the order files and messages list them.
    pub const ALL: [UnreadableFrames; 2] = [UnreadableFrames::Stop, UnreadableFrames::Skip];

    /// Whether this is the default (left out of configuration files, as before the setting).
    pub fn is_stop(&self) -> bool {
        *self == UnreadableFrames::Stop
    }
}

/// Consecutive unreadable frames a skipping reader passes over before it stops: a folder gone
/// or a disk failing is not a frame to skip.
pub const MAX_SKIPPED_IN_A_ROW: usize = 64;

/// Frames a reader skipped: how many times, and the first few with their errors.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct SkippedFrames {
    /// Reads that skipped a frame (a frame met again in a later epoch counts again).
    pub count: u64,
    /// The first [`SkippedFrames::NAMED`] of them: the error, which names the file.
    pub first: Vec<String>,
}

impl SkippedFrames {
    /// Errors kept by name.
    pub const NAMED: usize = 8;
}

/// The part of a frame its consumer will read, given the frame's labels (in the source's
/// layout, camera mm) and its size (width, height; pixels): `None` for the whole frame.
pub type NeededPixels<'a> = &'a dyn Fn(&[[f64; 3]], (usize, usize)) -> Option<PixelBox>;

/// A per-thread reader of a [`LabelledFrames`] source.
pub trait FrameReader {
    /// Reads frame `index` (taken modulo the source's length when it is finite).
    fn read(&mut self, index: u64) -> Result<LabelledFrame<'_>, SourceError>;

    /// Reads frame `index` for a consumer that reads only the pixels `needed` names: a reader
    /// that makes its frames (a renderer) may make only those, exactly as in the whole frame,
    /// and leave the rest without readings. A file is read whole.
    fn read_part(&mut self, index: u64, needed: NeededPixels<'_>) -> Result<LabelledFrame<'_>, SourceError> {
        let _ = needed;
        self.read(index)
    }
}

/// A set or stream of labelled depth frames.
pub trait LabelledFrames: Send + Sync {
    /// Distinct frames; `None` for an endless stream.
    fn len(&self) -> Option<usize>;
    /// Whether the set is finite and empty.
    fn is_empty(&self) -> bool {
        self.len() == Some(0)
    }
    /// The camera of every frame (the labels' convention).
    fn camera(&self) -> CameraIntrinsics;
    /// The joint layout of every frame's labels.
    fn layout(&self) -> JointLayout;
    /// What frame `index` is called in messages (a file path, or stream and index).
    fn frame_name(&self, index: u64) -> String;
    /// A reader for the calling thread.
    fn reader(&self) -> Box<dyn FrameReader + '_>;
    /// The frames skipped as unreadable so far, by every reader ([`UnreadableFrames::Skip`];
    /// none for a source that cannot have unreadable frames).
    fn skipped(&self) -> SkippedFrames {
        SkippedFrames::default()
    }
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
    /// The joints labelled: any layout, each joint placed on the hand model where its dataset
    /// defines it (`synth::layouts::labels_in`).
    pub layout: JointLayout,
}

impl SynthFrames {
    /// The training stream of `seed` (cycling its first `repeat` frames unless 0), labelled
    /// with the canonical hand.
    pub fn train(config: SynthConfig, seed: u64, repeat: usize) -> Self {
        Self { config, seed, repeat: repeat as u64, layout: JointLayout::Canonical21 }
    }

    /// The fixed held-out stream of `seed`: the frames `handtree synth --seed seed` writes to
    /// `test/`, never coinciding with a training frame.
    pub fn test(config: SynthConfig, seed: u64) -> Self {
        Self { config, seed: seed ^ TEST_STREAM_SALT, repeat: 0, layout: JointLayout::Canonical21 }
    }

    /// The same stream labelled in `layout`.
    pub fn labelled(self, layout: JointLayout) -> Self {
        Self { layout, ..self }
    }
}

struct SynthReader<'a> {
    source: &'a SynthFrames,
    synth: Synthesizer,
    joints: Vec<[f64; 3]>,
}

impl FrameReader for SynthReader<'_> {
    fn read(&mut self, index: u64) -> Result<LabelledFrame<'_>, SourceError> {
        self.read_part(index, &|_, _| None)
    }

    /// Renders only the pixels needed (and what the sensor's effects read around them).
    fn read_part(&mut self, index: u64, needed: NeededPixels<'_>) -> Result<LabelledFrame<'_>, SourceError> {
        let index = if self.source.repeat > 0 { index % self.source.repeat } else { index };
        let config = &self.source.config;
        let (layout, y_down, size) =
            (self.source.layout, config.camera.is_y_down(), (config.width, config.height));
        let joints = &mut self.joints;
        let mut labels = |s: &crate::synth::SynthSample| {
            crate::synth::layouts::labels_into(layout, &s.joints, joints);
            if y_down {
                joints.iter_mut().for_each(|p| p[1] = -p[1]);
            }
            needed(joints, size)
        };
        self.synth.generate_within(self.source.seed, index, &mut labels);
        Ok(LabelledFrame { depth: self.synth.depth(), joints: &self.joints })
    }
}

impl LabelledFrames for SynthFrames {
    fn len(&self) -> Option<usize> {
        (self.repeat > 0).then_some(self.repeat as usize)
    }
    /// The distribution's camera in the networks' convention (y up; NYU's already is).
    fn camera(&self) -> CameraIntrinsics {
        self.config.camera.y_up()
    }
    fn layout(&self) -> JointLayout {
        self.layout
    }
    fn frame_name(&self, index: u64) -> String {
        format!("synthetic stream {:#x}, frame {index}", self.seed)
    }
    fn reader(&self) -> Box<dyn FrameReader + '_> {
        Box::new(SynthReader {
            source: self,
            synth: Synthesizer::new(self.config.clone()),
            joints: Vec::new(),
        })
    }
}

/// The frames of a dataset on disk (any [`FrameSource`]: an NYU folder, an ICVL label file, an
/// MSRA subject set), labelled in a chosen joint layout, optionally thinned by the paper's
/// redundancy removal, cycled.
#[derive(Clone)]
pub struct DatasetFrames {
    source: Arc<dyn FrameSource + Send>,
    name: String,
    layout: JointLayout,
    /// For each joint of `layout`, its index in the source's labels.
    selection: Vec<usize>,
    /// The source frames in the set, in order.
    frames: Vec<usize>,
    /// What a reader does with an unreadable frame.
    unreadable: UnreadableFrames,
    /// What the readers skipped (shared by every reader of the set).
    skipped: Arc<std::sync::Mutex<SkippedFrames>>,
}

impl std::fmt::Debug for DatasetFrames {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "DatasetFrames({}, {}, {} frames)", self.name, self.layout, self.frames.len())
    }
}

impl DatasetFrames {
    /// Every frame of `source` (called `name` in messages), labelled in `layout`.
    pub fn new(
        source: Arc<dyn FrameSource + Send>,
        name: &str,
        layout: JointLayout,
    ) -> Result<Self, SourceError> {
        let labels = source.layout();
        let selection = layout.selection_from(labels).ok_or_else(|| SourceError::Layout {
            source_name: name.to_string(),
            labels,
            wanted: layout,
        })?;
        if source.is_empty() {
            return Err(SourceError::Empty(name.to_string()));
        }
        let frames = (0..source.len()).collect();
        Ok(Self {
            source,
            name: name.to_string(),
            layout,
            selection,
            frames,
            unreadable: UnreadableFrames::Stop,
            skipped: Arc::default(),
        })
    }

    /// The same set, reading unreadable frames by `policy`.
    pub fn on_unreadable(self, policy: UnreadableFrames) -> Self {
        Self { unreadable: policy, ..self }
    }

    /// The paper's redundancy removal ("Data augmentation"): drops every frame whose labels lie
    /// within `threshold_mm` (largest joint distance, camera mm, the run's joints) of a frame
    /// kept before it. Returns (frames before, frames kept).
    pub fn remove_redundant(&mut self, threshold_mm: f64) -> (usize, usize) {
        let before = self.frames.len();
        let (mut all, mut poses) = (Vec::new(), Vec::with_capacity(before * self.selection.len()));
        for &i in &self.frames {
            self.labels_into(i, &mut all, &mut poses);
        }
        let kept = remove_redundant(&poses, self.selection.len(), threshold_mm);
        self.frames = kept.into_iter().map(|k| self.frames[k]).collect();
        (before, self.frames.len())
    }

    /// Appends the labels of source frame `i` in the set's layout to `out` (`all`: a buffer for
    /// the source's own labels).
    fn labels_into(&self, i: usize, all: &mut Vec<[f64; 3]>, out: &mut Vec<[f64; 3]>) {
        self.source.joints_into(i, all);
        let flip = if self.source.camera().is_y_down() { -1.0 } else { 1.0 };
        out.extend(self.selection.iter().map(|&j| [all[j][0], flip * all[j][1], all[j][2]]));
    }

    /// The source frame of set frame `index`.
    pub fn source_frame(&self, index: u64) -> usize {
        self.frames[(index % self.frames.len() as u64) as usize]
    }
}

struct DatasetReader<'a> {
    set: &'a DatasetFrames,
    scratch: PngScratch,
    depth: DepthImage,
    source_joints: Vec<[f64; 3]>,
    joints: Vec<[f64; 3]>,
}

impl FrameReader for DatasetReader<'_> {
    fn read(&mut self, index: u64) -> Result<LabelledFrame<'_>, SourceError> {
        let mut i = self.set.source_frame(index);
        let mut skipped_here = 0;
        while let Err(error) = self.set.source.read_depth_into(i, &mut self.depth, &mut self.scratch) {
            if self.set.unreadable == UnreadableFrames::Stop || skipped_here == MAX_SKIPPED_IN_A_ROW {
                return Err(error.into());
            }
            skipped_here += 1;
            {
                let mut log = self.set.skipped.lock().unwrap_or_else(|p| p.into_inner());
                log.count += 1;
                if log.first.len() < SkippedFrames::NAMED {
                    log.first.push(error.to_string());
                }
            }
            i = self.set.source_frame(index + skipped_here as u64);
        }
        self.joints.clear();
        self.set.labels_into(i, &mut self.source_joints, &mut self.joints);
        Ok(LabelledFrame { depth: &self.depth, joints: &self.joints })
    }
}

impl LabelledFrames for DatasetFrames {
    fn len(&self) -> Option<usize> {
        Some(self.frames.len())
    }
    /// The source's camera in the networks' convention (y up): a y-down dataset (ICVL,
    /// HANDS2017) has its labels' y flipped with it, so that every run learns one convention.
    fn camera(&self) -> CameraIntrinsics {
        self.source.camera().y_up()
    }
    fn layout(&self) -> JointLayout {
        self.layout
    }
    fn frame_name(&self, index: u64) -> String {
        self.source.depth_path(self.source_frame(index)).display().to_string()
    }
    fn skipped(&self) -> SkippedFrames {
        self.skipped.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }
    fn reader(&self) -> Box<dyn FrameReader + '_> {
        Box::new(DatasetReader {
            set: self,
            scratch: PngScratch::default(),
            depth: DepthImage::zeros(0, 0),
            source_joints: Vec::new(),
            joints: Vec::new(),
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
        let a = r.read(0).unwrap().joints.to_vec();
        assert_eq!(r.read(2).unwrap().joints, a);
        assert_ne!(r.read(1).unwrap().joints, a);
        assert_ne!(test.reader().read(0).unwrap().joints, a);
    }

    /// A synthetic frame read in part is rendered where it is needed (given its labels, as the
    /// whole read gives them) and has no readings far from there; none where nothing is.
    #[test]
    fn a_synthetic_frame_is_made_only_where_it_is_needed() {
        let frames = SynthFrames::train(SynthConfig::realistic(), 3, 0);
        let mut r = frames.reader();
        let labels = r.read(5).unwrap().joints.to_vec();
        let readings = |d: &DepthImage| d.pixels().iter().filter(|&&z| z > 0.0).count();
        let whole = readings(r.read(5).unwrap().depth);
        let b = PixelBox { u0: 200, v0: 150, u1: 300, v1: 250 };
        let needed = |joints: &[[f64; 3]], size| {
            assert_eq!((joints, size), (&labels[..], (640, 480)));
            Some(b)
        };
        let part = r.read_part(5, &needed).unwrap();
        assert_eq!(part.joints, &labels[..]);
        let pad = crate::synth::SensorModel::REACH_PX;
        assert!(readings(part.depth) <= (100 + 2 * pad) * (100 + 2 * pad), "{}", readings(part.depth));
        assert!(whole > 4 * readings(part.depth), "{whole} readings in the whole frame");
        // No pixels: the labels alone, nothing drawn.
        let labels_only = r.read_part(5, &|_, _| Some(PixelBox::default())).unwrap();
        assert_eq!((labels_only.joints, readings(labels_only.depth)), (&labels[..], 0));
    }

    /// A y-down dataset (ICVL's camera) is seen y up, its labels' y flipped with it: the same
    /// pixels and depths.
    #[test]
    fn a_y_down_dataset_is_seen_y_up() {
        let dir = tempfile::tempdir().unwrap();
        crate::synth::layouts::write_icvl(dir.path(), &SynthConfig::default(), 4, 2, 2).unwrap();
        let set = crate::frames::IcvlSet::open(
            &dir.path().join("Training/labels.txt"),
            &dir.path().join("Training/Depth"),
        )
        .unwrap();
        let source_camera = set.camera();
        let raw = set.joints(0);
        let frames = DatasetFrames::new(Arc::new(set), "icvl", JointLayout::Icvl16).unwrap();
        let (camera, mut reader) = (frames.camera(), frames.reader());
        assert!(source_camera.is_y_down() && !camera.is_y_down());
        let seen = reader.read(0).unwrap().joints.to_vec();
        for (a, b) in raw.iter().zip(&seen) {
            let (ua, ub) = (source_camera.xyz_to_uvd(*a), camera.xyz_to_uvd(*b));
            assert!((0..3).all(|k| (ua[k] - ub[k]).abs() < 1e-9), "{ua:?} vs {ub:?}");
            assert_eq!(a[1], -b[1]);
        }
    }

    /// An unreadable frame stops a reader by default, naming its file; with `Skip`, the next
    /// frame takes its place, counted and named; too many in a row stop it all the same.
    #[test]
    fn an_unreadable_frame_stops_or_is_skipped() {
        let dir = tempfile::tempdir().unwrap();
        crate::synth::layouts::write_icvl(dir.path(), &SynthConfig::default(), 4, 4, 1).unwrap();
        let open = || {
            let set = crate::frames::IcvlSet::open(
                &dir.path().join("Training/labels.txt"),
                &dir.path().join("Training/Depth"),
            )
            .unwrap();
            DatasetFrames::new(Arc::new(set), "icvl", JointLayout::Icvl16).unwrap()
        };
        let clean = open();
        let (depth2, joints2) = {
            let mut r = clean.reader();
            let f = r.read(2).unwrap();
            (f.depth.clone(), f.joints.to_vec())
        };
        let bad = std::path::PathBuf::from(clean.frame_name(1));
        let bytes = std::fs::read(&bad).unwrap();
        std::fs::write(&bad, &bytes[..bytes.len() / 3]).unwrap();
        let name = bad.file_name().unwrap().to_string_lossy().into_owned();

        let stop = open();
        let Err(e) = stop.reader().read(1).map(|_| ()) else { panic!("a truncated frame was read") };
        assert!(e.to_string().contains(&name), "{e}");
        assert_eq!(stop.skipped().count, 0);

        let skip = open().on_unreadable(UnreadableFrames::Skip);
        let mut r = skip.reader();
        let f = r.read(1).unwrap();
        assert_eq!((f.depth, f.joints), (&depth2, &joints2[..]));
        assert!(r.read(0).is_ok() && r.read(5).is_ok(), "frame 5 is frame 1 again, skipped again");
        let skipped = skip.skipped();
        assert_eq!(skipped.count, 2);
        assert!(skipped.first[0].contains(&name), "{skipped:?}");

        // Every frame unreadable: the reader gives up after MAX_SKIPPED_IN_A_ROW.
        for k in 0..4 {
            std::fs::write(clean.frame_name(k), b"gone").unwrap();
        }
        let all_bad = open().on_unreadable(UnreadableFrames::Skip);
        assert!(all_bad.reader().read(0).is_err());
        assert_eq!(all_bad.skipped().count, MAX_SKIPPED_IN_A_ROW as u64);
    }
}
