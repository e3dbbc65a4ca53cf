//! Live use: frames from a [`DepthSource`] (a replay, a camera), the hand localised and followed
//! ([`HandTracker`], refined by the run's centre network as on `predict`'s depth path), the pose
//! network (on the fastest engine the CPU has), and the result streamed to a page in the
//! browser (`server`): the depth frame with the crop box, the crop with the skeleton, the
//! skeleton in 3D, the frame rate and the time of each stage. Optionally recorded in the
//! field's format and scored against the source's labels (handtree-eval).
//!
//! The loop handles one frame at a time, newest first: a source that runs ahead drops frames
//! (a camera's behaviour), a page that falls behind skips them; nothing queues.

pub mod message;
pub mod server;
pub mod stats;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::Instant;

use handtree_core::{
    Dataset, DepthImage, HandTracker, JointLayout, Located, TrackerParams, distance, write_atomic,
};
use handtree_data::{DepthSource, Next};
use handtree_eval::PoseTable;
use handtree_eval::metrics::JointErrors;
use handtree_model::inference::Predictor;

pub use message::FrameHeader;
pub use server::{PageStats, ServeError, Server};
pub use stats::StageTimes;
use stats::{Rolling, SessionTimes};

/// Why a live session stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// The page's server could not start.
    #[error(transparent)]
    Serve(#[from] ServeError),
    /// The recording could not be written (the message names the file).
    #[error("{0}")]
    Record(String),
    /// A thread of the session could not be started.
    #[error("cannot start the session's threads: {0}")]
    Spawn(#[from] std::io::Error),
    /// The model's networks could not be set up for the session.
    #[error("{0}")]
    Model(String),
}

/// How a session runs.
#[derive(Debug, Clone)]
pub struct LiveOptions {
    /// The address the page is served on: 127.0.0.1 by default; another (a LAN's) only when
    /// asked, since the page has no authentication.
    pub bind: std::net::IpAddr,
    /// The page's port (0: any free port).
    pub port: u16,
    /// Where to record the frames with a hand, the predictions (and labels) in the field's
    /// format, and the session's summary.
    pub record: Option<PathBuf>,
    /// The dataset whose evaluated joints the recording's predictions are written in (the
    /// run's own layout where it does not predict them).
    pub dataset: Dataset,
    /// How the hand is found and followed.
    pub tracker: TrackerParams,
}

/// Progress of a session (the command line prints it).
pub trait Observer {
    /// The page is served at `url`.
    fn serving(&mut self, _url: &str) {}
    /// A frame was handled.
    fn frame(&mut self, _header: &FrameHeader) {}
    /// A frame could not be read and was skipped.
    fn unreadable(&mut self, _index: u64, _error: &str) {}
}

/// A labelled frame counts as tracked when its predicted palm centre lies this near the
/// labels' palm centre (mm).
pub const TRACKED_MM: f64 = 30.0;

/// What a session did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LiveSummary {
    /// The source, as it describes itself.
    pub source: String,
    /// Frames handled (with or without a hand).
    pub frames: u64,
    /// Frames in which a hand was found and its pose predicted.
    pub predicted: u64,
    /// Frames the source dropped because the path was late, viewers skipped, and frames that
    /// could not be read.
    pub dropped: u64,
    /// See `dropped`.
    pub skipped: u64,
    /// See `dropped`.
    pub unreadable: u64,
    /// Seconds from the first frame to the last.
    pub seconds: f64,
    /// Frames handled per second over the session.
    pub fps: f64,
    /// Median milliseconds per stage over the session.
    pub stages: StageTimes,
    /// The longest time between two frames handed over (ms): the session's worst stall.
    pub longest_gap_ms: f64,
    /// Mean 3D error of the predictions against the source's labels (mm), where it has them.
    pub mean_error_mm: Option<f64>,
    /// Frames the errors were measured on.
    pub scored_frames: u64,
    /// Frames with labels, predicted or not.
    pub labelled_frames: u64,
    /// Labelled frames whose predicted palm centre lies within [`TRACKED_MM`] of the labels'
    /// (a frame without a hand found counts as lost).
    pub tracked_frames: u64,
    /// What the page last reported (frames drawn, its frame rate).
    pub page: PageStats,
    /// The inference engine.
    pub engine: String,
}

/// What the locating stage hands to the pose network's.
enum Found {
    /// A frame, with when it was asked for and when it arrived, where its hand is, the
    /// milliseconds that took, and the frames the source had dropped by then.
    Frame {
        t0: Instant,
        t_read: Instant,
        frame: handtree_data::DepthFrame,
        state: &'static str,
        centre: Option<[f64; 3]>,
        localise_ms: f64,
        dropped: u64,
    },
    /// A frame the source could not read.
    Unreadable { index: u64, error: String },
}

/// Milliseconds from `a` to `b`.
fn ms(a: Instant, b: Instant) -> f64 {
    (b - a).as_secs_f64() * 1e3
}

/// Frames written by a background thread, so that recording does not slow the loop.
struct Recorder {
    dir: PathBuf,
    frames: Option<mpsc::Sender<(PathBuf, DepthImage)>>,
    writer: Option<std::thread::JoinHandle<Result<(), String>>>,
    uvd: Vec<[f64; 3]>,
    labels_uvd: Vec<[f64; 3]>,
    count: usize,
}

impl Recorder {
    fn start(dir: &Path) -> Result<Self, LiveError> {
        std::fs::create_dir_all(dir)
            .map_err(|e| LiveError::Record(format!("{}: cannot create: {e}", dir.display())))?;
        let (tx, rx) = mpsc::channel::<(PathBuf, DepthImage)>();
        let writer = std::thread::spawn(move || {
            for (path, depth) in rx {
                handtree_data::nyu::write_depth(&path, &depth).map_err(|e| e.to_string())?;
            }
            Ok(())
        });
        Ok(Self {
            dir: dir.to_path_buf(),
            frames: Some(tx),
            writer: Some(writer),
            uvd: Vec::new(),
            labels_uvd: Vec::new(),
            count: 0,
        })
    }

    fn record(
        &mut self,
        depth: &DepthImage,
        uvd: impl Iterator<Item = [f64; 3]>,
        labels: Option<Vec<[f64; 3]>>,
    ) {
        let path = self.dir.join(handtree_data::nyu::depth_file_name(0, self.count));
        self.count += 1;
        if let Some(tx) = &self.frames {
            let _ = tx.send((path, depth.clone()));
        }
        self.uvd.extend(uvd);
        self.labels_uvd.extend(labels.into_iter().flatten());
    }

    /// Waits for the frames, then writes the predictions (and labels) and the summary.
    fn finish(mut self, joints: usize, summary: &LiveSummary) -> Result<(), LiveError> {
        drop(self.frames.take());
        if let Some(w) = self.writer.take() {
            w.join()
                .map_err(|_| LiveError::Record("the frame writer stopped".into()))?
                .map_err(LiveError::Record)?;
        }
        let write = |name: &str, uvd: &[[f64; 3]]| {
            let path = self.dir.join(name);
            PoseTable::new(joints, uvd.to_vec())
                .write(&path)
                .map_err(|e| LiveError::Record(format!("{}: {e}", path.display())))
        };
        write("predictions_uvd.txt", &self.uvd)?;
        if self.labels_uvd.len() == self.uvd.len() && !self.labels_uvd.is_empty() {
            write("labels_uvd.txt", &self.labels_uvd)?;
        }
        let path = self.dir.join("live.json");
        let json = serde_json::to_string_pretty(summary).expect("JSON");
        write_atomic(&path, json.as_bytes())
            .map_err(|e| LiveError::Record(format!("{}: {e}", path.display())))
    }
}

/// Runs a session until the source ends or `stop` is set, serving the page meanwhile.
pub fn run(
    source: &mut dyn DepthSource,
    predictor: &Predictor,
    engine: &str,
    options: &LiveOptions,
    stop: &AtomicBool,
    observer: &mut dyn Observer,
) -> Result<LiveSummary, LiveError> {
    let model = predictor.model();
    let own = model.config.model.joints;
    let hello = message::hello(own, &source.describe(), &model.config.name, engine);
    let server = Server::start(options.bind, options.port, hello)?;
    observer.serving(&format!("http://{}/", server.address()));
    let sensor = source.sensor();
    // The networks' convention (y up): a source's positive fy gives the same pixels.
    let camera = sensor.camera().y_up();
    // The locating stage has a core of its own (one thread).
    let mut finder = predictor.centre_finder(1).map_err(|e| LiveError::Model(e.to_string()))?;
    predictor.warm_up(&mut finder, &camera, sensor.width, sensor.height);
    // The recording's joints: the dataset's evaluated ones where the run predicts them.
    let (_, selection) = model.output_layout(options.dataset.eval_layout());
    // Scoring against the labels: the labels' joints, taken from the run's.
    let scoring: Option<(JointLayout, Vec<usize>)> =
        source.labels().and_then(|l| l.selection_from(own).map(|s| (l, s)));
    let record_labels = source.labels().and_then(|l| options.dataset.eval_layout().selection_from(l));
    let mut recorder = options.record.as_deref().map(Recorder::start).transpose()?;
    let (mut rolling, mut session) = (Rolling::default(), SessionTimes::default());
    let (mut frames, mut predicted, mut unreadable) = (0u64, 0u64, 0u64);
    let (mut error_sum, mut scored) = (0.0, 0u64);
    let (mut labelled, mut tracked) = (0u64, 0u64);
    let mut bytes = Vec::new();
    let mut first: Option<Instant> = None;
    let mut last = Instant::now();
    let mut dropped = 0;
    // Three stages on their own threads, each handing its one frame to the next as that one
    // takes it (rendezvous channels: nothing queues, a source that runs ahead still drops):
    // reading, locating (the tracker and the centre network), and this thread's pose network,
    // page and recording. A frame's centre depends on the last frame's centre, never on its
    // pose, so on 2 cores the stages overlap and a frame costs the slowest stage, not the sum.
    std::thread::scope(|scope| -> Result<(), LiveError> {
        let (read_tx, read_rx) = mpsc::sync_channel::<(Instant, Instant, Next, u64)>(0);
        let (found_tx, found_rx) = mpsc::sync_channel::<Found>(0);
        let source = &mut *source;
        let stage = |name: &str| std::thread::Builder::new().name(format!("live-{name}"));
        stage("read").spawn_scoped(scope, move || {
            while !stop.load(Ordering::Relaxed) {
                let t0 = Instant::now();
                let next = source.next();
                // The source waits for the frame's time; reading starts when it is due.
                let t_read = Instant::now();
                let end = matches!(next, Next::End);
                if read_tx.send((t0, t_read, next, source.dropped())).is_err() || end {
                    break;
                }
            }
        })?;
        let tracker = options.tracker;
        let camera = &camera;
        stage("locate").spawn_scoped(scope, move || {
            let mut tracker = HandTracker::new(tracker);
            for (t0, t_read, next, dropped) in read_rx {
                let found = match next {
                    Next::Frame(frame) => {
                        let t_start = Instant::now();
                        let tracked = finder.track(&mut tracker, &frame.depth, camera, &mut |_, _| {});
                        let (located, centre) = (tracked.located, tracked.centre);
                        let localise_ms = ms(t_start, Instant::now());
                        Found::Frame {
                            t0,
                            t_read,
                            frame,
                            state: located.name(),
                            centre,
                            localise_ms,
                            dropped,
                        }
                    }
                    Next::Unreadable { index, error } => {
                        Found::Unreadable { index, error: error.to_string() }
                    }
                    Next::End => break,
                };
                if found_tx.send(found).is_err() {
                    break;
                }
            }
        })?;
        for found in found_rx {
            let (t0, t_read, frame, state, centre, localise_ms) = match found {
                Found::Unreadable { index, error } => {
                    unreadable += 1;
                    observer.unreadable(index, &error);
                    continue;
                }
                Found::Frame { t0, t_read, frame, state, centre, localise_ms, dropped: d } => {
                    dropped = d;
                    (t0, t_read, frame, state, centre, localise_ms)
                }
            };
            first.get_or_insert(t0);
            let read_ms = frame.read_ms;
            let t_start = Instant::now();
            let prediction = centre.and_then(|c| predictor.predict_at(&frame.depth, camera, c).ok());
            let t_inferred = Instant::now();
            frames += 1;
            let mut header = FrameHeader {
                index: frame.index,
                state: if prediction.is_some() { state } else { Located::NoHand.name() },
                fps: rolling.fps(),
                stages: rolling.medians(),
                dropped,
                skipped: server.skipped(),
                unreadable,
                preview: message::preview_size(frame.depth.width(), frame.depth.height()),
                crop_size: 0,
                crop_box: Vec::new(),
                joints_2d: Vec::new(),
                joints_3d: Vec::new(),
                centre,
                error_mm: None,
                mean_error_mm: None,
            };
            let mut near_far = (400.0, 1600.0);
            if let (Some(_), Some(_)) = (&scoring, &frame.labels) {
                labelled += 1;
            }
            if let (Some(p), Some(c)) = (&prediction, centre) {
                predicted += 1;
                let t = p.crop.transform();
                let s = t.spec().size as f64;
                header.crop_size = t.spec().size;
                header.crop_box =
                    [[0.0, 0.0], [s, 0.0], [s, s], [0.0, s]].map(|[u, v]| t.image_uv(u, v)).to_vec();
                header.joints_2d = p.joints.iter().map(|&j| t.forward(j)).map(|[u, v, _]| [u, v]).collect();
                header.joints_3d = p.joints.iter().map(|j| [j[0] - c[0], j[1] - c[1], j[2] - c[2]]).collect();
                let half = t.spec().cube_mm as f32 / 2.0;
                near_far = (c[2] as f32 - half, c[2] as f32 + 2.0 * half);
                if let (Some((layout, sel)), Some(labels)) = (&scoring, &frame.labels) {
                    let pred: Vec<[f64; 3]> = sel.iter().map(|&j| p.joints[j]).collect();
                    let e = JointErrors::between(layout.len(), labels, &pred).mean();
                    header.error_mm = Some(e);
                    error_sum += e;
                    scored += 1;
                    let (a, b) = (layout.hand().palm_centre(&pred), layout.hand().palm_centre(labels));
                    if distance(a, b) <= TRACKED_MM {
                        tracked += 1;
                    }
                }
                if let Some(r) = &mut recorder {
                    let labels = match (&record_labels, &frame.labels) {
                        (Some(sel), Some(l)) => Some(sel.iter().map(|&j| camera.xyz_to_uvd(l[j])).collect()),
                        _ => None,
                    };
                    r.record(&frame.depth, selection.iter().map(|&j| camera.xyz_to_uvd(p.joints[j])), labels);
                }
            }
            header.mean_error_mm = (scored > 0).then(|| error_sum / scored as f64);
            message::encode_frame(
                &header,
                &frame.depth,
                near_far,
                prediction.as_ref().map(|p| &p.crop),
                &mut bytes,
            );
            server.publish(std::mem::take(&mut bytes));
            let t_sent = Instant::now();
            let times = StageTimes {
                read_ms,
                localise_ms,
                infer_ms: ms(t_start, t_inferred),
                send_ms: ms(t_inferred, t_sent),
                total_ms: read_ms + ms(t_read, t_sent),
            };
            rolling.push(times);
            session.push(&times, t_sent);
            last = t_sent;
            server.set_stats(
                serde_json::json!({
                    "frames": frames, "predicted": predicted, "fps": rolling.fps(), "stages": rolling.medians(),
                    "dropped": dropped, "skipped": server.skipped(), "unreadable": unreadable,
                    "viewers": server.viewers(), "page": server.page_stats(),
                })
                .to_string(),
            );
            observer.frame(&header);
        }
        Ok(())
    })?;
    let seconds = first.map_or(0.0, |f| (last - f).as_secs_f64());
    let summary = LiveSummary {
        source: source.describe(),
        frames,
        predicted,
        dropped: source.dropped(),
        skipped: server.skipped(),
        unreadable,
        seconds,
        fps: if seconds > 0.0 { (frames.saturating_sub(1)) as f64 / seconds } else { 0.0 },
        stages: session.medians(),
        longest_gap_ms: session.longest_gap_ms(),
        mean_error_mm: (scored > 0).then(|| error_sum / scored as f64),
        scored_frames: scored,
        labelled_frames: labelled,
        tracked_frames: tracked,
        page: server.page_stats(),
        engine: engine.to_string(),
    };
    if let Some(r) = recorder {
        r.finish(selection.len(), &summary)?;
    }
    Ok(summary)
}
