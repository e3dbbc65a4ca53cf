//! Depth sources for live use: something that hands out depth frames one after another at a
//! camera's rate. [`ReplaySource`] plays frames from disk (a folder in NYU's format, such as
//! `handtree synth --sequence` writes, or a dataset's test split) at their recorded rate or a
//! given one, and behaves as a camera does: a consumer that falls behind gets the frame due now,
//! and the frames it missed are counted as dropped. Camera drivers (OpenNI2, libfreenect,
//! RealSense) implement the same trait.
//!
//! [`Sensor`] is a camera's intrinsics and depth scale, from a small TOML file or built in (the
//! datasets' cameras).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use handtree_core::{CameraIntrinsics, Dataset, DepthImage, JointLayout};
use serde::{Deserialize, Serialize};

use crate::dataset_root::test_frames;
use crate::error::{DataError, read_text};
use crate::frames::read_camera_depth;
use crate::nyu::NyuDir;

/// A camera: its intrinsics (in the convention of the labels and predictions) and the scale of
/// its raw depth values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sensor {
    /// Focal lengths and principal point (pixels). A negative `fy` flips v (NYU's y-up labels).
    pub fx: f64,
    /// See `fx`.
    pub fy: f64,
    /// Principal point u (pixels).
    pub cx: f64,
    /// Principal point v (pixels).
    pub cy: f64,
    /// Image size (pixels).
    pub width: usize,
    /// See `width`.
    pub height: usize,
    /// Millimetres per raw depth unit (1 for sensors and files in mm; 0.1 or 0.125 for some
    /// drivers' sub-millimetre units).
    #[serde(default = "one")]
    pub depth_scale_mm: f64,
}

fn one() -> f64 {
    1.0
}

impl Sensor {
    /// The camera of `dataset`'s frames (NYU's Kinect v1, ICVL's and MSRA's Creative cameras).
    pub fn of_dataset(dataset: Dataset) -> Self {
        let c = dataset.camera();
        let (width, height) = dataset.image_size();
        Self { fx: c.fx, fy: c.fy, cx: c.cx, cy: c.cy, width, height, depth_scale_mm: 1.0 }
    }

    /// The camera of a live stream of `width` x `height` frames: `given` (a `--camera` file)
    /// where its size is the stream's, else `default` (`None`: the stream needs a file). The
    /// error says what does not fit, for the caller to name the source.
    pub fn for_stream(
        given: Option<Sensor>,
        width: usize,
        height: usize,
        default: impl FnOnce() -> Option<Sensor>,
    ) -> Result<Sensor, String> {
        match given {
            Some(s) if (s.width, s.height) != (width, height) => Err(format!(
                "the camera file says {}x{}; the depth stream is {width}x{height}",
                s.width, s.height
            )),
            Some(s) => Ok(s),
            None => default().ok_or_else(|| {
                format!("its depth stream is {width}x{height}: give its intrinsics with --camera")
            }),
        }
    }

    /// A sensor from a TOML file (the fields of [`Sensor`]); errors name the file.
    pub fn read(path: &Path) -> Result<Self, DataError> {
        Self::parse(&read_text(path)?, path)
    }

    /// A sensor from a camera file's text (`path` names it in errors).
    pub fn parse(text: &str, path: &Path) -> Result<Self, DataError> {
        let s: Sensor = toml::from_str(text).map_err(|e| DataError::format(path, e.to_string()))?;
        let finite = [s.fx, s.fy, s.cx, s.cy, s.depth_scale_mm].iter().all(|v| v.is_finite());
        let size_ok = (1..=16384).contains(&s.width) && (1..=16384).contains(&s.height);
        if !finite || s.fx == 0.0 || s.fy == 0.0 || s.depth_scale_mm <= 0.0 || !size_ok {
            return Err(DataError::format(
                path,
                "fx, fy and depth_scale_mm must be finite and non-zero, the size 1 to 16384 pixels a side",
            ));
        }
        Ok(s)
    }

    /// The camera file's text ([`Sensor::read`] reads it back).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a sensor is plain numbers")
    }

    /// The intrinsics.
    pub fn camera(&self) -> CameraIntrinsics {
        CameraIntrinsics { fx: self.fx, fy: self.fy, cx: self.cx, cy: self.cy }
    }
}

/// One frame of a source.
#[derive(Debug, Clone)]
pub struct DepthFrame {
    /// Its position in the source (a replay's frame number).
    pub index: u64,
    /// Depth in mm (0 = no reading).
    pub depth: DepthImage,
    /// Its labels in camera mm, where the source has them (a labelled replay).
    pub labels: Option<Vec<[f64; 3]>>,
    /// Milliseconds spent reading and decoding it (not waiting for it).
    pub read_ms: f64,
}

/// What a source gives next.
#[derive(Debug)]
pub enum Next {
    /// A frame.
    Frame(DepthFrame),
    /// Frame `index` could not be read; the source goes on.
    Unreadable {
        /// Its position.
        index: u64,
        /// Why.
        error: DataError,
    },
    /// The source has ended.
    End,
}

/// A stream of depth frames at a camera's rate.
pub trait DepthSource: Send {
    /// The camera.
    fn sensor(&self) -> Sensor;
    /// The layout of the labels frames carry, if any.
    fn labels(&self) -> Option<JointLayout>;
    /// A short description for messages ("replay of 300 frames in out/seq/test at 30 fps").
    fn describe(&self) -> String;
    /// Waits for the next frame (a live source blocks until the camera delivers one).
    fn next(&mut self) -> Next;
    /// Frames the consumer was too slow for (skipped to stay live).
    fn dropped(&self) -> u64;
}

/// Frames from disk played as a camera: frame k is due k / fps seconds after the first was
/// taken (fps 0: each as soon as asked for).
pub struct ReplaySource {
    paths: Vec<PathBuf>,
    labels: Option<(JointLayout, Vec<Vec<[f64; 3]>>)>,
    sensor: Sensor,
    /// What the sensor is called in messages (a camera file, or the dataset's camera).
    camera_name: String,
    fps: f64,
    origin: Option<Instant>,
    /// Frames taken (or dropped) since the first: frame k of the stream is due k / fps after it.
    played: usize,
    /// The next frame's position in the folder.
    next: usize,
    dropped: u64,
    folder: PathBuf,
    /// Play again from the first frame at the end ([`Self::looping`]).
    looping: bool,
}

impl ReplaySource {
    /// Opens `path`: a folder in NYU's format with `joint_data.mat` (labelled), as `handtree
    /// synth` writes and NYU's own `test/` is; a dataset root (`dataset` names it) whose test
    /// split is played in the field's order; or any folder of depth files (`.png`, read by what
    /// they hold: 16-bit grey in the camera's unit or NYU's 8-bit RGB; MSRA's `.bin`), in
    /// natural order of their names, without labels. `fps` is the rate (frames/s; 0: as fast
    /// as the consumer takes them).
    pub fn open(path: &Path, dataset: Dataset, fps: f64) -> Result<Self, DataError> {
        if !(fps.is_finite() && fps >= 0.0) {
            return Err(DataError::format(path, format!("replay rate {fps} frames/s is not a rate")));
        }
        if !path.is_dir() {
            return Err(DataError::format(path, "not a folder of depth frames"));
        }
        let nyu_format = matches!(dataset, Dataset::Nyu | Dataset::Synth);
        let dataset_root = match dataset {
            Dataset::Nyu | Dataset::Synth => path.join("test").is_dir(),
            Dataset::Icvl => path.join("Testing").is_dir(),
            Dataset::Msra => path.join("P0").is_dir(),
            Dataset::Hands2017 => path.join(crate::hands2017::TEST_FRAMES).is_file(),
        };
        let (paths, labels) = if nyu_format && path.join("joint_data.mat").is_file() {
            let dir = NyuDir::open(path, 0)?;
            let paths: Vec<PathBuf> = (0..dir.len()).map(|i| dir.depth_path(i)).collect();
            let layout = dir.labels.layout();
            let labels = (0..dir.len()).map(|i| dir.labels.xyz(0, i).to_vec()).collect();
            (paths, Some((layout, labels)))
        } else if dataset_root {
            (test_frames(dataset, path, None)?.into_iter().map(|f| f.path).collect(), None)
        } else {
            (depth_files(path, if dataset == Dataset::Msra { "bin" } else { "png" })?, None)
        };
        if paths.is_empty() {
            return Err(DataError::format(path, "holds no depth frames"));
        }
        let sensor = Sensor::of_dataset(dataset);
        Ok(Self {
            paths,
            labels,
            sensor,
            camera_name: format!("{dataset}'s camera"),
            fps,
            origin: None,
            played: 0,
            next: 0,
            dropped: 0,
            folder: path.to_path_buf(),
            looping: false,
        })
    }

    /// Frames in the replay.
    pub fn len(&self) -> usize {
        self.paths.len()
    }

    /// Whether the replay is empty (never: `open` refuses one).
    pub fn is_empty(&self) -> bool {
        self.paths.is_empty()
    }

    /// Plays the folder again from its first frame each time it ends, until the consumer stops
    /// (soak tests, a demo left running). Frame positions (and labels) restart with each pass.
    pub fn looping(self) -> Self {
        Self { looping: true, ..self }
    }

    /// Plays the frames as seen by `sensor` (a camera file for a user's own recordings: its
    /// intrinsics, and its depth unit applied to every 16-bit frame), called `name` in messages.
    /// The first frame is read to check that it is the camera's: a camera file of another size
    /// is refused here, naming both (a later frame that is not is skipped and counted).
    pub fn with_sensor(mut self, sensor: Sensor, name: &str) -> Result<Self, DataError> {
        read_camera_depth(&self.paths[0], &sensor, name)?;
        self.sensor = sensor;
        self.camera_name = name.to_string();
        Ok(self)
    }
}

/// The files of `dir` ending in `.ext`, in natural order (`frame_2` before `frame_10`).
fn depth_files(dir: &Path, ext: &str) -> Result<Vec<PathBuf>, DataError> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| DataError::io(dir, e))?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x.eq_ignore_ascii_case(ext)))
        .collect();
    files.sort_by_cached_key(|p| natural_key(&p.file_name().unwrap_or_default().to_string_lossy()));
    Ok(files)
}

/// A sort key that compares runs of digits as numbers.
fn natural_key(name: &str) -> Vec<(String, u128)> {
    let mut key = Vec::new();
    let mut text = String::new();
    let mut chars = name.chars().peekable();
    while let Some(c) = chars.next() {
        if c.is_ascii_digit() {
            let mut n = c.to_digit(10).unwrap_or(0) as u128;
            while let Some(d) = chars.peek().and_then(|d| d.to_digit(10)) {
                n = n.saturating_mul(10).saturating_add(d as u128);
                chars.next();
            }
            key.push((std::mem::take(&mut text), n));
        } else {
            text.push(c);
        }
    }
    key.push((text, 0));
    key
}

impl DepthSource for ReplaySource {
    fn sensor(&self) -> Sensor {
        self.sensor
    }

    fn labels(&self) -> Option<JointLayout> {
        self.labels.as_ref().map(|(l, _)| *l)
    }

    fn describe(&self) -> String {
        let rate = if self.fps > 0.0 { format!("{} frames/s", self.fps) } else { "full speed".into() };
        format!("replay of {} frames of {} at {rate}", self.paths.len(), self.folder.display())
    }

    fn next(&mut self) -> Next {
        if self.fps > 0.0 {
            let now = Instant::now();
            let origin = *self.origin.get_or_insert(now);
            let due = (now - origin).as_secs_f64() * self.fps;
            if due.floor() as usize > self.played {
                // Late: a camera would have delivered these already; the newest one is taken.
                let mut skip = due.floor() as usize - self.played;
                if !self.looping {
                    skip = skip.min(self.paths.len().saturating_sub(self.next));
                }
                self.dropped += skip as u64;
                self.played += skip;
                self.next += skip;
            } else {
                let at = origin + Duration::from_secs_f64(self.played as f64 / self.fps);
                std::thread::sleep(at.saturating_duration_since(now));
            }
        }
        if self.looping {
            self.next %= self.paths.len();
        }
        let Some(path) = self.paths.get(self.next) else { return Next::End };
        let index = self.next as u64;
        self.next += 1;
        self.played += 1;
        let t0 = Instant::now();
        match read_camera_depth(path, &self.sensor, &self.camera_name) {
            Ok(depth) => {
                let labels = self.labels.as_ref().map(|(_, l)| l[index as usize].clone());
                Next::Frame(DepthFrame { index, depth, labels, read_ms: t0.elapsed().as_secs_f64() * 1e3 })
            }
            Err(error) => Next::Unreadable { index, error },
        }
    }

    fn dropped(&self) -> u64 {
        self.dropped
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::writer::write_split;
    use crate::synth::{Motion, SynthConfig};

    fn sequence(dir: &Path, n: usize) {
        let config =
            SynthConfig { motion: Motion::Sequence { keyframe_every: 10 }, ..SynthConfig::default() };
        write_split(dir, &config, 4, n, &|_| {}).unwrap();
    }

    /// Full speed: every frame in order with its labels, then the end.
    #[test]
    fn a_replay_gives_every_frame_then_ends() {
        let dir = tempfile::tempdir().unwrap();
        sequence(dir.path(), 5);
        let mut source = ReplaySource::open(dir.path(), Dataset::Synth, 0.0).unwrap();
        assert_eq!((source.len(), source.labels()), (5, Some(JointLayout::Canonical21)));
        for k in 0..5 {
            let Next::Frame(f) = source.next() else { panic!("frame {k}") };
            assert_eq!((f.index, f.labels.unwrap().len()), (k, 21));
        }
        assert!(matches!(source.next(), Next::End));
        assert_eq!(source.dropped(), 0);
    }

    /// At a rate, frames come no sooner than due, and a consumer that falls behind gets the
    /// frame due now, the missed ones counted; an unreadable frame is reported and skipped.
    #[test]
    fn a_replay_keeps_its_rate_and_drops_what_a_slow_consumer_misses() {
        let dir = tempfile::tempdir().unwrap();
        sequence(dir.path(), 12);
        std::fs::write(dir.path().join(crate::nyu::depth_file_name(0, 11)), b"not a png").unwrap();
        let mut source = ReplaySource::open(dir.path(), Dataset::Synth, 100.0).unwrap();
        let t0 = Instant::now();
        for _ in 0..3 {
            assert!(matches!(source.next(), Next::Frame(_)));
        }
        assert!(t0.elapsed() >= Duration::from_millis(19), "three frames at 100/s take 20 ms");
        std::thread::sleep(Duration::from_millis(65));
        let Next::Frame(f) = source.next() else { panic!("a frame") };
        assert!(f.index >= 8, "late by 6 frames, got frame {}", f.index);
        assert_eq!(source.dropped(), f.index - 3);
        loop {
            match source.next() {
                Next::Frame(_) => {}
                Next::Unreadable { index, error } => {
                    assert_eq!(index, 11);
                    assert!(error.to_string().contains("depth_1_0000012.png"), "{error}");
                }
                Next::End => break,
            }
        }
    }

    /// A looping replay starts again at its end, labels with their frames, and keeps its rate
    /// across the seam.
    #[test]
    fn a_looping_replay_starts_again_at_its_end() {
        let dir = tempfile::tempdir().unwrap();
        sequence(dir.path(), 5);
        let mut once = ReplaySource::open(dir.path(), Dataset::Synth, 0.0).unwrap();
        let first: Vec<DepthFrame> = (0..5)
            .map(|_| match once.next() {
                Next::Frame(f) => f,
                _ => panic!("a frame"),
            })
            .collect();
        // 50 frames/s: a frame is dropped only if this thread is held off for 20 ms (a loaded
        // host held it off for over 5 ms at 200/s).
        let mut source = ReplaySource::open(dir.path(), Dataset::Synth, 50.0).unwrap().looping();
        let t0 = Instant::now();
        for k in 0..12 {
            let Next::Frame(f) = source.next() else { panic!("frame {k}: the loop ended") };
            assert_eq!(f.index, (k % 5) as u64);
            assert_eq!(f.labels, first[k % 5].labels);
            assert_eq!(f.depth, first[k % 5].depth);
        }
        assert!(t0.elapsed() >= Duration::from_millis(218), "12 frames at 50/s take 220 ms");
        assert_eq!(source.dropped(), 0);
    }

    #[test]
    fn a_plain_folder_plays_in_natural_order() {
        assert!(natural_key("f2.png") < natural_key("f10.png"));
        let dir = tempfile::tempdir().unwrap();
        // Frames of ICVL's camera's size (a frame of another size is unreadable).
        let mut depth = DepthImage::zeros(320, 240);
        for (name, d) in [("f10.png", 10.0), ("f2.png", 2.0), ("notes.txt", 0.0)] {
            depth.pixels_mut()[0] = d;
            if name.ends_with(".png") {
                crate::icvl::write_depth(&dir.path().join(name), &depth).unwrap();
            } else {
                std::fs::write(dir.path().join(name), b"x").unwrap();
            }
        }
        let mut source = ReplaySource::open(dir.path(), Dataset::Icvl, 0.0).unwrap();
        assert_eq!((source.len(), source.labels()), (2, None));
        let firsts: Vec<f32> = (0..2)
            .map(|_| match source.next() {
                Next::Frame(f) => f.depth.pixels()[0],
                other => panic!("{other:?}"),
            })
            .collect();
        assert_eq!(firsts, [2.0, 10.0]);
    }

    #[test]
    fn a_camera_file_is_read_and_checked() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cam.toml");
        std::fs::write(&path, "fx = 475.0\nfy = 475.0\ncx = 320.0\ncy = 240.0\nwidth = 640\nheight = 480\n")
            .unwrap();
        let s = Sensor::read(&path).unwrap();
        assert_eq!((s.fx, s.depth_scale_mm), (475.0, 1.0));
        std::fs::write(&path, "fx = 0.0\nfy = 1.0\ncx = 0.0\ncy = 0.0\nwidth = 1\nheight = 1\n").unwrap();
        assert!(Sensor::read(&path).unwrap_err().to_string().contains("cam.toml"));
        std::fs::write(&path, "fx = 1.0\nfy = 1.0\n").unwrap();
        assert!(Sensor::read(&path).unwrap_err().to_string().contains("cam.toml"));
        assert_eq!(Sensor::of_dataset(Dataset::Nyu).camera(), Dataset::Nyu.camera());
    }
}
