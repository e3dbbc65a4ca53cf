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

/// Arguments of `handtree live`.
#[derive(Args, Debug)]
pub struct LiveArgs {
    /// The trained run (the demo's by default).
    #[arg(long, default_value = "runs/demo")]
    model: PathBuf,
    /// The depth source: a folder to replay (NYU's format, as `handtree synth --sequence`
    /// writes; or a dataset root, whose test split is played), or `kinect` / `kinect:N` for a
    /// Kinect v1 through libfreenect (a binary built with `--features libfreenect`; its depth
    /// is described by NYU's camera unless --camera says otherwise).
    #[arg(long)]
    source: PathBuf,
    /// File format and camera of the source.
    #[arg(long, default_value = "synth")]
    dataset: Dataset,
    /// The camera, where it is not the dataset's: a TOML file with fx, fy, cx, cy, width,
    /// height and depth_scale_mm (millimetres per raw depth unit).
    #[arg(long)]
    camera: Option<PathBuf>,
    /// Replay rate (frames/s; 0: as fast as the path runs). A late path drops frames, as a
    /// camera would.
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// The page's port on 127.0.0.1.
    #[arg(long, default_value_t = 8000)]
    port: u16,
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
    let sensor = args.camera.as_deref().map(Sensor::read).transpose()?;
    let mut source: Box<dyn DepthSource> = match kinect_index(&args.source)? {
        Some(index) => open_kinect(index, sensor)?,
        None => {
            let replay = ReplaySource::open(&args.source, args.dataset, args.fps)?;
            Box::new(match sensor {
                Some(s) => replay.with_sensor(s),
                None => replay,
            })
        }
    };
    let engine = args.engine.unwrap_or_else(Engine::fastest);
    let predictor = Predictor::load(&args.model, handtree_model::Device::Cpu, engine)
        .with_context(|| format!("{}: cannot load the run", args.model.display()))?;
    let engine_name = predictor.model().engine().name();
    println!("{} with {} on {engine_name}", source.describe(), args.model.display());
    let options = LiveOptions {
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
         localise {:.2}, infer {:.2}, send {:.2}; dropped {}, skipped by the page {}, unreadable {}",
        s.frames,
        s.seconds,
        s.fps,
        s.predicted,
        s.stages.total_ms,
        s.stages.read_ms,
        s.stages.localise_ms,
        s.stages.infer_ms,
        s.stages.send_ms,
        s.dropped,
        s.skipped,
        s.unreadable
    );
    if let Some(e) = s.mean_error_mm {
        println!("mean 3D error against the source's labels: {e:.2} mm over {} frames", s.scored_frames);
    }
    println!("page: {} frames shown, {:.1} frames/s at the end", s.page.shown, s.page.fps);
    if let Some(dir) = &args.record {
        println!("recorded into {} (predictions_uvd.txt, live.json)", dir.display());
    }
    Ok(())
}

/// The device index of a `kinect` / `kinect:N` source (`None`: a folder; an existing folder of
/// that name is a folder).
fn kinect_index(source: &std::path::Path) -> Result<Option<i32>> {
    let Some(name) = source.to_str().filter(|_| !source.exists()) else { return Ok(None) };
    match name.strip_prefix("kinect") {
        Some("") => Ok(Some(0)),
        Some(rest) => match rest.strip_prefix(':').map(str::parse::<i32>) {
            Some(Ok(i)) if i >= 0 => Ok(Some(i)),
            _ => bail!("--source {name}: a Kinect is `kinect` or `kinect:N` (N = 0, 1, ...)"),
        },
        None => Ok(None),
    }
}

#[cfg(feature = "libfreenect")]
fn open_kinect(index: i32, sensor: Option<Sensor>) -> Result<Box<dyn DepthSource>> {
    let sensor = sensor.unwrap_or_else(|| Sensor::of_dataset(handtree_core::Dataset::Nyu));
    Ok(Box::new(handtree_data::kinect::KinectSource::open(index, sensor)?))
}

#[cfg(not(feature = "libfreenect"))]
fn open_kinect(index: i32, _sensor: Option<Sensor>) -> Result<Box<dyn DepthSource>> {
    bail!(
        "--source kinect:{index}: this binary was built without the Kinect source; install \
         libfreenect-dev (Debian) and build with `cargo build --release --features libfreenect`"
    )
}
