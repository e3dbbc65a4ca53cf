//! `handtree live`: a depth source through the live path (track, refine, infer on the fastest
//! engine) to a page on 127.0.0.1 that shows the frame, the crop, the skeleton in 2D and 3D and
//! the speed of every stage. Ctrl-C ends the session cleanly (the recording is completed).

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Args;
use handtree_core::{Dataset, TrackerParams};
use handtree_data::{DepthSource, ReplaySource, Sensor};
use handtree_live::{FrameHeader, LiveOptions, Observer};
use handtree_model::inference::Predictor;
use handtree_model::model::Engine;

use crate::commands::camera::{CameraArg, camera_name};
use crate::commands::hand_arg::HandArg;
use crate::commands::model_arg::ModelArg;

/// Arguments of `handtree live`.
#[derive(Args, Debug)]
pub struct LiveArgs {
    /// The trained model.
    #[command(flatten)]
    model: ModelArg,
    /// The depth source: a folder to replay (NYU's format, as `handtree synth --sequence`
    /// writes; or a dataset root, whose test split is played); `kinect` / `kinect:N` for a
    /// Kinect v1 through libfreenect (a binary built with `--features libfreenect`); an
    /// OpenNI2 recording `FILE.oni` (played at its recorded rate), `openni2` for the first
    /// OpenNI2 camera or `openni2:URI` for one by its URI (a binary built with `--features
    /// openni2`); a RealSense recording `FILE.bag` / `FILE.db3`, `realsense` for the first
    /// RealSense camera or `realsense:SERIAL` (a binary built with `--features realsense`).
    /// Kinect and OpenNI2 frames at 640x480 are described by NYU's camera, RealSense frames by
    /// their stream's intrinsics, unless --camera says otherwise.
    #[arg(long)]
    source: PathBuf,
    /// File format and camera of the source.
    #[arg(long, default_value = "synth")]
    dataset: Dataset,
    /// The source's camera.
    #[command(flatten)]
    camera: CameraArg,
    /// The hand in front of the camera.
    #[command(flatten)]
    hand: HandArg,
    /// Replay rate of a folder or an OpenNI2 recording (frames/s; 0: as fast as the path runs,
    /// every frame). A late path drops frames, as a camera would.
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// Play a folder again from its first frame each time it ends, until Ctrl-C (a soak test,
    /// a demo left running).
    #[arg(long = "loop")]
    looping: bool,
    /// The page's port.
    #[arg(long, default_value_t = 8000)]
    port: u16,
    /// The address to serve the page on: 127.0.0.1 (this machine only) unless given; an
    /// address of a LAN (or 0.0.0.0, every interface) lets other machines watch, and the page
    /// has no authentication.
    #[arg(long, default_value = "127.0.0.1")]
    bind: std::net::IpAddr,
    /// Record the frames with a hand, the predictions (and the source's labels) in the field's
    /// format, and live.json, into this folder.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Inference engine (default: the fastest installed: onnxruntime-int8, else libtorch).
    #[arg(long, value_parser = crate::commands::device::engine_arg())]
    engine: Option<Engine>,
}

/// Set by Ctrl-C: the session ends after the frame in hand.
static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_interrupt(_: libc::c_int) {
    STOP.store(true, Ordering::Relaxed);
}

/// Prints where the page is, a status line a second, and warnings for unreadable frames.
struct Console {
    last: Instant,
}

impl Observer for Console {
    fn serving(&mut self, url: &str) {
        println!("serving {url} (open it in a browser; Ctrl-C ends the session)");
    }
    fn frame(&mut self, h: &FrameHeader) {
        if self.last.elapsed() >= Duration::from_secs(1) {
            self.last = Instant::now();
            let error = h.mean_error_mm.map(|e| format!(", mean error {e:.1} mm")).unwrap_or_default();
            println!(
                "frame {}: {}, {:.1} frames/s, per frame {:.1} ms (read {:.1}, localise {:.1}, infer {:.1}, send {:.1}){error}",
                h.index,
                h.state,
                h.fps,
                h.stages.total_ms,
                h.stages.read_ms,
                h.stages.localise_ms,
                h.stages.infer_ms,
                h.stages.send_ms
            );
        }
    }
    fn unreadable(&mut self, index: u64, error: &str) {
        eprintln!("warning: frame {index} skipped: {error}");
    }
}

/// Runs `handtree live`.
pub fn run(args: LiveArgs) -> Result<()> {
    if !(args.fps.is_finite() && args.fps >= 0.0) {
        bail!("--fps must be 0 (full speed) or a positive rate");
    }
    let sensor = args.camera.sensor()?;
    let kind = SourceKind::of(&args.source)?;
    if args.looping && kind != SourceKind::Folder {
        bail!("--loop plays a folder of frames again; --source {} is not one", args.source.display());
    }
    let mut source: Box<dyn DepthSource> = match kind {
        SourceKind::Kinect(index) => open_kinect(index, sensor)?,
        SourceKind::OpenNi2(uri) => open_openni2(uri.as_deref(), sensor, args.fps)?,
        SourceKind::RealSense(target) => open_realsense(target.as_deref(), sensor, args.fps)?,
        SourceKind::Folder => {
            let mut replay = ReplaySource::open(&args.source, args.dataset, args.fps)?;
            if args.looping {
                replay = replay.looping();
            }
            Box::new(match sensor {
                Some(s) => replay.with_sensor(s, &camera_name(args.camera.camera.as_deref()))?,
                None => replay,
            })
        }
    };
    let model = args.model.resolve()?;
    let engine = args.engine.unwrap_or_else(Engine::fastest);
    // The session locates each frame's hand on one core while the pose network runs on the
    // others (handtree_live::run): the pose network's engine takes the cores less that one.
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    handtree_model::set_threads(cores.saturating_sub(1));
    let predictor = Predictor::load(&model, handtree_model::Device::Cpu, engine)
        .with_context(|| format!("{}: cannot load the run", model.display()))?
        .with_hand(args.hand.hand);
    let predictor = args.model.apply(predictor);
    let engine_name = predictor.model().engine().name();
    println!("{} with {} on {engine_name}", source.describe(), model.display());
    if !args.bind.is_loopback() {
        eprintln!(
            "warning: serving the page on {}:{}: it has no authentication; anyone who can reach \
             that address can watch the camera's frames",
            args.bind, args.port
        );
    }
    let options = LiveOptions {
        bind: args.bind,
        port: args.port,
        record: args.record.clone(),
        dataset: args.dataset,
        tracker: TrackerParams::default(),
    };
    // SAFETY: installing a handler that only stores to an atomic.
    unsafe {
        libc::signal(libc::SIGINT, on_interrupt as *const () as libc::sighandler_t);
    }
    let mut console = Console { last: Instant::now() };
    let s = handtree_live::run(&mut *source, &predictor, engine_name, &options, &STOP, &mut console)?;
    println!(
        "{} frames in {:.1} s: {:.1} frames/s, {} with a hand; per frame (median) {:.2} ms: read {:.2}, \
         localise {:.2}, infer {:.2}, send {:.2}; longest gap between frames {:.1} ms; dropped {}, skipped by \
         the page {}, unreadable {}",
        s.frames,
        s.seconds,
        s.fps,
        s.predicted,
        s.stages.total_ms,
        s.stages.read_ms,
        s.stages.localise_ms,
        s.stages.infer_ms,
        s.stages.send_ms,
        s.longest_gap_ms,
        s.dropped,
        s.skipped,
        s.unreadable
    );
    if let Some(e) = s.mean_error_mm {
        println!("mean 3D error against the source's labels: {e:.2} mm over {} frames", s.scored_frames);
    }
    if s.labelled_frames > 0 {
        println!(
            "tracked (palm centre within {:.0} mm of the labels'): {} of {} labelled frames ({:.1} %)",
            handtree_live::TRACKED_MM,
            s.tracked_frames,
            s.labelled_frames,
            100.0 * s.tracked_frames as f64 / s.labelled_frames as f64
        );
    }
    println!("page: {} frames shown, {:.1} frames/s at the end", s.page.shown, s.page.fps);
    if let Some(dir) = &args.record {
        println!("recorded into {} (predictions_uvd.txt, live.json)", dir.display());
    }
    Ok(())
}

/// What `--source` names.
#[derive(Debug, PartialEq)]
enum SourceKind {
    /// A folder of frames (or a dataset root) to replay.
    Folder,
    /// Kinect v1 number N through libfreenect.
    Kinect(i32),
    /// An OpenNI2 camera by URI (`None`: the first found) or a `.oni` recording by path.
    OpenNi2(Option<String>),
    /// A RealSense camera by serial number (`None`: the first found) or a `.bag` / `.db3`
    /// recording by path.
    RealSense(Option<String>),
}

impl SourceKind {
    /// `kinect`, `kinect:N`, `openni2`, `openni2:URI`, `realsense`, `realsense:SERIAL`, an
    /// existing `.oni`, `.bag` or `.db3` file, else a folder (an existing folder named like a
    /// camera is a folder).
    fn of(source: &std::path::Path) -> Result<Self> {
        let ext = |e: &str| source.extension().is_some_and(|x| x.eq_ignore_ascii_case(e));
        let path = || Some(source.to_string_lossy().into_owned());
        if source.is_file() && ext("oni") {
            return Ok(Self::OpenNi2(path()));
        }
        if source.is_file() && (ext("bag") || ext("db3")) {
            return Ok(Self::RealSense(path()));
        }
        let Some(name) = source.to_str().filter(|_| !source.exists()) else { return Ok(Self::Folder) };
        if let Some(rest) = name.strip_prefix("kinect") {
            return match rest {
                "" => Ok(Self::Kinect(0)),
                _ => match rest.strip_prefix(':').map(str::parse::<i32>) {
                    Some(Ok(i)) if i >= 0 => Ok(Self::Kinect(i)),
                    _ => bail!("--source {name}: a Kinect is `kinect` or `kinect:N` (N = 0, 1, ...)"),
                },
            };
        }
        if let Some(rest) = name.strip_prefix("openni2") {
            return match rest.strip_prefix(':') {
                None if rest.is_empty() => Ok(Self::OpenNi2(None)),
                Some(uri) if !uri.is_empty() => Ok(Self::OpenNi2(Some(uri.to_string()))),
                _ => bail!("--source {name}: an OpenNI2 camera is `openni2` or `openni2:URI`"),
            };
        }
        if let Some(rest) = name.strip_prefix("realsense") {
            return match rest.strip_prefix(':') {
                None if rest.is_empty() => Ok(Self::RealSense(None)),
                Some(serial) if !serial.is_empty() => Ok(Self::RealSense(Some(serial.to_string()))),
                _ => bail!("--source {name}: a RealSense camera is `realsense` or `realsense:SERIAL`"),
            };
        }
        if ext("oni") || ext("bag") || ext("db3") {
            bail!("--source {name}: no such recording");
        }
        Ok(Self::Folder)
    }
}

#[cfg(feature = "libfreenect")]
fn open_kinect(index: i32, sensor: Option<Sensor>) -> Result<Box<dyn DepthSource>> {
    Ok(Box::new(handtree_data::kinect::KinectSource::open(index, sensor)?))
}

#[cfg(not(feature = "libfreenect"))]
fn open_kinect(index: i32, _sensor: Option<Sensor>) -> Result<Box<dyn DepthSource>> {
    bail!(
        "--source kinect:{index}: this binary was built without the Kinect source; install \
         libfreenect-dev (Debian) and build with `cargo build --release --features libfreenect`"
    )
}

#[cfg(feature = "openni2")]
fn open_openni2(uri: Option<&str>, sensor: Option<Sensor>, fps: f64) -> Result<Box<dyn DepthSource>> {
    Ok(Box::new(handtree_data::oni::OpenNi2Source::open(uri, sensor, fps)?))
}

#[cfg(not(feature = "openni2"))]
fn open_openni2(uri: Option<&str>, _sensor: Option<Sensor>, _fps: f64) -> Result<Box<dyn DepthSource>> {
    bail!(
        "--source {}: this binary was built without the OpenNI2 source; install libopenni2-dev \
         (Debian) and build with `cargo build --release --features openni2`",
        uri.unwrap_or("openni2")
    )
}

#[cfg(feature = "realsense")]
fn open_realsense(target: Option<&str>, sensor: Option<Sensor>, fps: f64) -> Result<Box<dyn DepthSource>> {
    Ok(Box::new(handtree_data::realsense::RealSenseSource::open(target, sensor, fps)?))
}

#[cfg(not(feature = "realsense"))]
fn open_realsense(target: Option<&str>, _sensor: Option<Sensor>, _fps: f64) -> Result<Box<dyn DepthSource>> {
    bail!(
        "--source {}: this binary was built without the RealSense source; build with `cargo build \
         --release --features realsense` (librealsense2 is loaded when the source opens: docs/live.md)",
        target.unwrap_or("realsense")
    )
}

#[cfg(test)]
mod tests {
    use super::SourceKind;
    use std::path::Path;

    #[test]
    fn sources_are_named_as_documented() {
        let dir = tempfile::tempdir().unwrap();
        let oni = dir.path().join("rec.oni");
        std::fs::write(&oni, b"").unwrap();
        let kind = |s: &str| SourceKind::of(Path::new(s)).map_err(|e| e.to_string());
        assert_eq!(kind("kinect"), Ok(SourceKind::Kinect(0)));
        assert_eq!(kind("kinect:2"), Ok(SourceKind::Kinect(2)));
        assert!(kind("kinect:x").unwrap_err().contains("kinect:N"));
        assert_eq!(kind("openni2"), Ok(SourceKind::OpenNi2(None)));
        assert_eq!(kind("openni2:1d27/0601@1/3"), Ok(SourceKind::OpenNi2(Some("1d27/0601@1/3".into()))));
        assert!(kind("openni2:").unwrap_err().contains("openni2:URI"));
        assert_eq!(
            kind(oni.to_str().unwrap()),
            Ok(SourceKind::OpenNi2(Some(oni.to_string_lossy().into_owned())))
        );
        assert!(kind("missing.oni").unwrap_err().contains("no such recording"));
        assert_eq!(kind("realsense"), Ok(SourceKind::RealSense(None)));
        assert_eq!(kind("realsense:123622270732"), Ok(SourceKind::RealSense(Some("123622270732".into()))));
        assert!(kind("realsense:").unwrap_err().contains("realsense:SERIAL"));
        let bag = dir.path().join("rec.db3");
        std::fs::write(&bag, b"").unwrap();
        assert_eq!(
            kind(bag.to_str().unwrap()),
            Ok(SourceKind::RealSense(Some(bag.to_string_lossy().into_owned())))
        );
        assert!(kind("missing.bag").unwrap_err().contains("no such recording"));
        assert_eq!(kind(dir.path().to_str().unwrap()), Ok(SourceKind::Folder));
    }
}
