//! OpenNI2 recordings (`.oni`) and OpenNI2 cameras as a live [`DepthSource`].
//!
//! [`OniWriter`] writes a depth-only `.oni` file record for record as OpenNI2's own recorder
//! (`OniRecorder.cpp`, file format 1.0.1.0) lays it out: the file header, the depth node with
//! its video mode, field of view and pixel format as properties, one uncompressed (`NONE`
//! codec) frame of 16-bit mm per record, the seek table and the end record. It is always built:
//! it is how the tests, and a user without a camera, make recordings that OpenNI2's file
//! player (`libOniFile`, in Debian's `libopenni2-0`) replays.
//!
//! `OpenNi2Source` (cargo feature `openni2`; Debian's `libopenni2-dev`) opens a camera by its
//! OpenNI2 URI (PrimeSense, Asus Xtion, Kinect through a driver), or a `.oni` file, which
//! OpenNI2 plays at its recorded rate as if it were the camera.
//!
//! All multi-byte fields are little-endian (the recorder writes its packed structs in the
//! host's order, and every platform OpenNI2 supports is little-endian).

use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use handtree_core::DepthImage;

use crate::depth_source::Sensor;
use crate::error::DataError;

/// Record types (OpenNI2's `OniDataRecords.h`).
const NODE_ADDED: u32 = 0x0D;
const INT_PROPERTY: u32 = 0x03;
const GENERAL_PROPERTY: u32 = 0x06;
const NODE_REMOVED: u32 = 0x07;
const NODE_DATA_BEGIN: u32 = 0x08;
const NODE_STATE_READY: u32 = 0x09;
const NEW_DATA: u32 = 0x0A;
const END: u32 = 0x0B;
const SEEK_TABLE: u32 = 0x0E;
/// "NIR\0", the magic of every record.
const RECORD_MAGIC: u32 = 0x0052_494E;
/// Record header: magic, type, node id, fields size (header included), payload size (u32
/// each), undo position (u64).
const RECORD_HEADER: usize = 28;
/// The depth node's id (the recorder numbers attached streams from 1).
const DEPTH_NODE: u32 = 1;
/// OpenNI's node type of a depth generator.
const NODE_TYPE_DEPTH: u32 = 2;
/// The uncompressed codec's id, `'N' 'O' 'N' 'E'`.
const CODEC_NONE: u32 = u32::from_le_bytes(*b"NONE");
/// `ONI_PIXEL_FORMAT_DEPTH_1_MM`.
pub const PIXEL_FORMAT_DEPTH_1_MM: u32 = 100;
/// `ONI_PIXEL_FORMAT_DEPTH_100_UM`.
pub const PIXEL_FORMAT_DEPTH_100_UM: u32 = 101;
/// OpenNI 1's `XN_PIXEL_FORMAT_GRAYSCALE_16_BIT`, which the recorder also stores.
const XN_GRAYSCALE_16: u64 = 4;
/// The deepest value a frame may hold (mm), recorded as `xnDeviceMaxDepth`.
const MAX_DEPTH_MM: u64 = 10_000;
/// Size of OpenNI's fixed string fields (`ONI_MAX_STR`).
const MAX_STR: usize = 256;

/// Writes a depth recording as OpenNI2's recorder does. Frames are added with
/// [`OniWriter::push`] at the recording's rate; [`OniWriter::finish`] writes the seek table
/// and moves the file into place (nothing is left at the path until then: a failed or
/// abandoned recording never looks like a finished one).
#[derive(Debug)]
pub struct OniWriter {
    path: PathBuf,
    partial: PathBuf,
    out: BufWriter<File>,
    pos: u64,
    width: usize,
    height: usize,
    fps: u32,
    node_added_pos: u64,
    last_data_pos: u64,
    /// Per frame: (timestamp in µs, position of its record).
    index: Vec<(u64, u64)>,
    pixels: Vec<u8>,
    finished: bool,
}

impl Drop for OniWriter {
    /// An unfinished recording leaves nothing behind.
    fn drop(&mut self) {
        if !self.finished {
            let _ = std::fs::remove_file(&self.partial);
        }
    }
}

impl OniWriter {
    /// Starts a recording at `path` of frames from `sensor` (its size, and its focal lengths
    /// as the field of view OpenNI2 reports) at `fps` frames per second (1-1000).
    pub fn create(path: &Path, sensor: &Sensor, fps: u32) -> Result<Self, DataError> {
        if !(1..=1000).contains(&fps) {
            return Err(DataError::format(
                path,
                format!("an OpenNI2 recording needs 1-1000 frames/s, not {fps}"),
            ));
        }
        if sensor.width == 0 || sensor.height == 0 || sensor.width > 1600 || sensor.height > 1200 {
            return Err(DataError::format(
                path,
                format!("OpenNI2 plays frames up to 1600x1200, not {}x{}", sensor.width, sensor.height),
            ));
        }
        let partial = path.with_extension("oni.partial");
        let file = File::create(&partial).map_err(|e| DataError::io(&partial, e))?;
        let mut w = Self {
            path: path.to_path_buf(),
            partial,
            out: BufWriter::new(file),
            pos: 0,
            width: sensor.width,
            height: sensor.height,
            fps,
            node_added_pos: 0,
            last_data_pos: 0,
            index: Vec::new(),
            pixels: Vec::with_capacity(sensor.width * sensor.height * 2),
            finished: false,
        };
        w.header(DEPTH_NODE)?;
        w.node_added(u32::MAX, u64::MAX, 0)?;
        let mut device = [0u8; MAX_STR];
        let name = b"handtree synthetic depth";
        device[..name.len()].copy_from_slice(name);
        w.general("oniOriginalDevice", &device)?;
        let frame_bytes = (w.width * w.height * 2) as u64;
        w.int("oniRequiredFrameSize", frame_bytes)?;
        w.int("xnIsGenerating", 1)?;
        w.int("xnDeviceMaxDepth", MAX_DEPTH_MM)?;
        w.int("xnSupportedMapOutputModesCount", 1)?;
        let mode: Vec<u8> =
            [w.width as u32, w.height as u32, fps].iter().flat_map(|v| v.to_le_bytes()).collect();
        w.general("xnSupportedMapOutputModes", &mode)?;
        w.general("xnMapOutputMode", &mode)?;
        // XnSupportedPixelFormats: a bit field whose fourth bit is 16-bit grayscale.
        w.general("xnSupportedPixelFormats", &8u32.to_le_bytes())?;
        w.int("xnPixelFormat", XN_GRAYSCALE_16)?;
        w.int("oniPixelFormat", PIXEL_FORMAT_DEPTH_1_MM as u64)?;
        let fov = |size: usize, f: f64| 2.0 * (size as f64 / (2.0 * f.abs())).atan();
        let fovs: Vec<u8> = [fov(w.width, sensor.fx), fov(w.height, sensor.fy)]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        w.general("xnFOV", &fovs)?;
        // Cropping (supported, off): the player hands out no frame without the property.
        // XnCropping: enabled (a 4-byte bool), then x, y offset and width, height (u16).
        w.int("Cropping", 1)?;
        w.general("xnCropping", &[0u8; 12])?;
        w.record(NODE_STATE_READY, DEPTH_NODE, 0, &[], &[])?;
        let mut begin = u32::MAX.to_le_bytes().to_vec();
        begin.extend_from_slice(&u64::MAX.to_le_bytes());
        w.record(NODE_DATA_BEGIN, DEPTH_NODE, 0, &begin, &[])?;
        Ok(w)
    }

    /// Appends one frame (mm; 0 = no reading), taken 1 / fps after the previous one. Depths
    /// are rounded to whole mm (the file's unit); a frame of another size, or a depth that is
    /// not a finite number of mm in 0-65535, is refused naming it.
    pub fn push(&mut self, depth: &DepthImage) -> Result<(), DataError> {
        let frame = self.index.len() + 1;
        if depth.width() != self.width || depth.height() != self.height {
            return Err(DataError::format(
                &self.path,
                format!(
                    "frame {frame} is {}x{}; the recording is {}x{}",
                    depth.width(),
                    depth.height(),
                    self.width,
                    self.height
                ),
            ));
        }
        self.pixels.clear();
        for &mm in depth.pixels() {
            if !(mm.is_finite() && (0.0..=65535.0).contains(&mm)) {
                return Err(DataError::format(&self.path, format!("frame {frame} has a depth of {mm} mm")));
            }
            self.pixels.extend_from_slice(&(mm.round() as u16).to_le_bytes());
        }
        let timestamp = (self.index.len() as u64 * 1_000_000) / self.fps as u64;
        let mut fields = timestamp.to_le_bytes().to_vec();
        fields.extend_from_slice(&(frame as u32).to_le_bytes());
        let at = self.pos;
        let pixels = std::mem::take(&mut self.pixels);
        let written = self.record(NEW_DATA, DEPTH_NODE, self.last_data_pos, &fields, &pixels);
        self.pixels = pixels;
        written?;
        self.last_data_pos = at;
        self.index.push((timestamp, at));
        Ok(())
    }

    /// Frames written so far.
    pub fn frames(&self) -> usize {
        self.index.len()
    }

    /// Ends the recording: the node's removal, its seek table, the end record, and the node's
    /// frame count and seek table position patched in; then the file is moved to its path.
    pub fn finish(mut self) -> Result<PathBuf, DataError> {
        if self.index.is_empty() {
            return Err(DataError::format(&self.path, "a recording needs at least one frame"));
        }
        self.record(NODE_REMOVED, DEPTH_NODE, self.node_added_pos, &[], &[])?;
        let seek_table_pos = self.pos;
        // One empty entry for frame 0, then per frame: timestamp (u64), configuration (u32),
        // position of its record (u64).
        let mut table = vec![0u8; 20];
        for &(timestamp, at) in &self.index {
            table.extend_from_slice(&timestamp.to_le_bytes());
            table.extend_from_slice(&0u32.to_le_bytes());
            table.extend_from_slice(&at.to_le_bytes());
        }
        self.record(SEEK_TABLE, DEPTH_NODE, 0, &[], &table)?;
        self.record(END, 0, 0, &[], &[])?;
        let last = self.index.last().expect("not empty").0;
        let frames = self.index.len() as u32;
        self.out.flush().map_err(|e| DataError::io(&self.partial, e))?;
        let io = |e| DataError::io(&self.partial, e);
        self.out.seek(SeekFrom::Start(self.node_added_pos)).map_err(io)?;
        self.pos = self.node_added_pos;
        self.node_added(frames, last, seek_table_pos)?;
        self.out.flush().map_err(|e| DataError::io(&self.partial, e))?;
        self.out.get_ref().sync_all().map_err(|e| DataError::io(&self.partial, e))?;
        std::fs::rename(&self.partial, &self.path).map_err(|e| DataError::io(&self.path, e))?;
        self.finished = true;
        Ok(self.path.clone())
    }

    /// The file header: "NI10", format version 1.0.1.0, the largest time stamp (the recorder
    /// leaves it unset), the largest node id.
    fn header(&mut self, max_node_id: u32) -> Result<(), DataError> {
        let mut h = b"NI10".to_vec();
        h.extend_from_slice(&[1, 0]);
        h.extend_from_slice(&1u16.to_le_bytes());
        h.extend_from_slice(&0u32.to_le_bytes());
        h.extend_from_slice(&u64::MAX.to_le_bytes());
        h.extend_from_slice(&max_node_id.to_le_bytes());
        self.write(&h)
    }

    /// The depth node: its name, type, codec, frame count, time stamps (µs) and the position of
    /// its seek table (0 until the recording ends).
    fn node_added(&mut self, frames: u32, max_timestamp: u64, seek_table: u64) -> Result<(), DataError> {
        let mut f = Vec::new();
        push_string(&mut f, "Depth");
        for v in [NODE_TYPE_DEPTH, CODEC_NONE, frames] {
            f.extend_from_slice(&v.to_le_bytes());
        }
        for v in [0, max_timestamp, seek_table] {
            f.extend_from_slice(&v.to_le_bytes());
        }
        self.node_added_pos = self.pos;
        self.record(NODE_ADDED, DEPTH_NODE, 0, &f, &[])
    }

    /// A property of the depth node: its name, the size of its value and the value (each is
    /// written once, so none has an earlier record to undo to).
    fn property(&mut self, kind: u32, name: &str, value: &[u8]) -> Result<(), DataError> {
        let mut f = Vec::new();
        push_string(&mut f, name);
        f.extend_from_slice(&(value.len() as u32).to_le_bytes());
        f.extend_from_slice(value);
        self.record(kind, DEPTH_NODE, 0, &f, &[])
    }

    /// A property whose value is bytes (a struct as OpenNI lays it out).
    fn general(&mut self, name: &str, value: &[u8]) -> Result<(), DataError> {
        self.property(GENERAL_PROPERTY, name, value)
    }

    /// An integer property (its value stored as 8 bytes).
    fn int(&mut self, name: &str, value: u64) -> Result<(), DataError> {
        self.property(INT_PROPERTY, name, &value.to_le_bytes())
    }

    /// One record: its header, `fields` (counted in the header's fields size) and `payload`.
    fn record(
        &mut self,
        kind: u32,
        node: u32,
        undo: u64,
        fields: &[u8],
        payload: &[u8],
    ) -> Result<(), DataError> {
        let mut h = Vec::with_capacity(RECORD_HEADER);
        for v in [RECORD_MAGIC, kind, node, (RECORD_HEADER + fields.len()) as u32, payload.len() as u32] {
            h.extend_from_slice(&v.to_le_bytes());
        }
        h.extend_from_slice(&undo.to_le_bytes());
        self.write(&h)?;
        self.write(fields)?;
        self.write(payload)
    }

    fn write(&mut self, bytes: &[u8]) -> Result<(), DataError> {
        self.out.write_all(bytes).map_err(|e| DataError::io(&self.partial, e))?;
        self.pos += bytes.len() as u64;
        Ok(())
    }
}

/// A string field: its length with the terminating NUL (u32), then its bytes and the NUL.
fn push_string(out: &mut Vec<u8>, s: &str) {
    out.extend_from_slice(&(s.len() as u32 + 1).to_le_bytes());
    out.extend_from_slice(s.as_bytes());
    out.push(0);
}

#[cfg(feature = "openni2")]
pub use device::OpenNi2Source;

#[cfg(feature = "openni2")]
mod device {
    use std::ffi::{CStr, CString, c_char, c_int, c_void};
    use std::time::Instant;

    use handtree_core::{DepthImage, JointLayout};

    use super::{PIXEL_FORMAT_DEPTH_1_MM, PIXEL_FORMAT_DEPTH_100_UM};
    use crate::depth_source::{DepthFrame, DepthSource, Next, Sensor};
    use crate::error::DataError;

    /// `OniVideoMode` (OniCTypes.h).
    #[repr(C)]
    #[derive(Default, Clone, Copy)]
    struct VideoMode {
        pixel_format: c_int,
        width: c_int,
        height: c_int,
        fps: c_int,
    }

    /// `OniFrame` (OniCTypes.h; not packed).
    #[repr(C)]
    struct Frame {
        data_size: c_int,
        data: *mut c_void,
        sensor_type: c_int,
        timestamp: u64,
        frame_index: c_int,
        width: c_int,
        height: c_int,
        video_mode: VideoMode,
        cropping_enabled: c_int,
        crop_origin_x: c_int,
        crop_origin_y: c_int,
        stride: c_int,
    }

    /// `ONI_API_VERSION` of OpenNI 2.2 (major * 1000 + minor).
    const API_VERSION: c_int = 2002;
    const STATUS_OK: c_int = 0;
    const STATUS_TIME_OUT: c_int = 102;
    const SENSOR_DEPTH: c_int = 3;
    const DEVICE_PLAYBACK_SPEED: c_int = 100;
    const DEVICE_PLAYBACK_REPEAT: c_int = 101;
    /// The playback speed at which the file player hands out a frame only when one is asked
    /// for (`XN_PLAYBACK_SPEED_MANUAL`; `oniWaitForAnyStream` asks).
    const PLAYBACK_MANUAL: f32 = -1.0;
    const STREAM_VIDEO_MODE: c_int = 3;
    const STREAM_NUMBER_OF_FRAMES: c_int = 8;
    /// How long `next` waits for a camera's frame before asking again (ms).
    const WAIT_MS: c_int = 2000;

    #[link(name = "OpenNI2")]
    unsafe extern "C" {
        fn oniInitialize(api_version: c_int) -> c_int;
        fn oniShutdown();
        fn oniGetExtendedError() -> *const c_char;
        fn oniDeviceOpen(uri: *const c_char, device: *mut *mut c_void) -> c_int;
        fn oniDeviceClose(device: *mut c_void) -> c_int;
        fn oniDeviceSetProperty(device: *mut c_void, id: c_int, data: *const c_void, size: c_int) -> c_int;
        fn oniDeviceCreateStream(device: *mut c_void, sensor: c_int, stream: *mut *mut c_void) -> c_int;
        fn oniStreamDestroy(stream: *mut c_void);
        fn oniStreamStart(stream: *mut c_void) -> c_int;
        fn oniStreamStop(stream: *mut c_void);
        fn oniStreamGetProperty(stream: *mut c_void, id: c_int, data: *mut c_void, size: *mut c_int)
        -> c_int;
        fn oniWaitForAnyStream(
            streams: *mut *mut c_void,
            n: c_int,
            index: *mut c_int,
            timeout: c_int,
        ) -> c_int;
        fn oniStreamReadFrame(stream: *mut c_void, frame: *mut *mut Frame) -> c_int;
        fn oniFrameRelease(frame: *mut Frame);
    }

    /// OpenNI2's explanation of its last failure.
    fn extended_error() -> String {
        // SAFETY: OpenNI2 returns a NUL-terminated string it owns (possibly empty), or null.
        let p = unsafe { oniGetExtendedError() };
        if p.is_null() {
            return String::new();
        }
        let s = unsafe { CStr::from_ptr(p) }.to_string_lossy().trim().to_string();
        if s.is_empty() { s } else { format!(": {s}") }
    }

    /// An OpenNI2 camera, or a `.oni` recording played at its recorded rate; frames in mm.
    pub struct OpenNi2Source {
        device: *mut c_void,
        stream: *mut c_void,
        sensor: Sensor,
        what: String,
        /// mm per raw unit of the stream's pixel format.
        scale: f32,
        /// Frames in the recording (`None` for a camera).
        recorded: Option<u64>,
        delivered: u64,
        last_index: u64,
        /// A recording's playback rate (frames/s; 0: frame by frame).
        fps: f64,
    }

    // SAFETY: OpenNI2's handles are used from one thread at a time: the source is moved
    // between threads, never shared (every call takes `&mut self` or ends in `drop`).
    unsafe impl Send for OpenNi2Source {}

    impl OpenNi2Source {
        /// Opens `uri` (a camera's OpenNI2 URI, `None` for the first camera found, or the path
        /// of a `.oni` file) and starts its depth stream. Frames are described by `sensor`
        /// (default: NYU's Kinect intrinsics at 640x480, the PrimeSense family's VGA mode; any
        /// other size needs `--camera`). A recording plays at `fps` frames per second (its
        /// recorded rate scaled; 0: every frame, each when the consumer asks for it); a camera
        /// runs at its own rate.
        pub fn open(uri: Option<&str>, sensor: Option<Sensor>, fps: f64) -> Result<Self, DataError> {
            let what = uri.map_or_else(|| "openni2".to_string(), str::to_string);
            let fail = |msg: String| DataError::format(std::path::Path::new(&what), msg);
            let c_uri =
                uri.map(|u| CString::new(u).map_err(|_| fail("a URI with a NUL byte".into()))).transpose()?;
            let is_file = uri.is_some_and(|u| std::path::Path::new(u).is_file());
            // SAFETY: plain OpenNI2 calls on handles it returned; every failure path undoes what
            // succeeded before it.
            unsafe {
                if oniInitialize(API_VERSION) != STATUS_OK {
                    return Err(fail(format!("OpenNI2 could not start{}", extended_error())));
                }
                let mut device = std::ptr::null_mut();
                let uri_ptr = c_uri.as_ref().map_or(std::ptr::null(), |c| c.as_ptr());
                if oniDeviceOpen(uri_ptr, &mut device) != STATUS_OK || device.is_null() {
                    let e = extended_error();
                    oniShutdown();
                    return Err(fail(format!("OpenNI2 could not open it{e}")));
                }
                let close = |device: *mut c_void, stream: *mut c_void| {
                    if !stream.is_null() {
                        oniStreamDestroy(stream);
                    }
                    oniDeviceClose(device);
                    oniShutdown();
                };
                if is_file {
                    // A recording ends instead of starting over.
                    let no: c_int = 0;
                    oniDeviceSetProperty(
                        device,
                        DEVICE_PLAYBACK_REPEAT,
                        &no as *const c_int as *const c_void,
                        4,
                    );
                }
                let mut stream = std::ptr::null_mut();
                if oniDeviceCreateStream(device, SENSOR_DEPTH, &mut stream) != STATUS_OK || stream.is_null() {
                    let e = extended_error();
                    close(device, std::ptr::null_mut());
                    return Err(fail(format!("it has no depth stream{e}")));
                }
                let mut mode = VideoMode::default();
                let mut size = std::mem::size_of::<VideoMode>() as c_int;
                let got = oniStreamGetProperty(
                    stream,
                    STREAM_VIDEO_MODE,
                    &mut mode as *mut VideoMode as *mut c_void,
                    &mut size,
                );
                let scale = match mode.pixel_format as u32 {
                    PIXEL_FORMAT_DEPTH_1_MM => 1.0,
                    PIXEL_FORMAT_DEPTH_100_UM => 0.1,
                    _ => 0.0,
                };
                if got != STATUS_OK || scale == 0.0 {
                    close(device, stream);
                    return Err(fail(format!(
                        "its depth stream's pixel format {} is neither 1 mm nor 100 µm",
                        mode.pixel_format
                    )));
                }
                let (width, height) = (mode.width.max(0) as usize, mode.height.max(0) as usize);
                let nyu = || {
                    ((width, height) == (640, 480)).then(|| Sensor::of_dataset(handtree_core::Dataset::Nyu))
                };
                let sensor = match Sensor::for_stream(sensor, width, height, nyu) {
                    Ok(s) => s,
                    Err(m) => {
                        close(device, stream);
                        return Err(fail(m));
                    }
                };
                let recorded = is_file.then(|| {
                    let mut n: c_int = 0;
                    let mut size = 4;
                    oniStreamGetProperty(
                        stream,
                        STREAM_NUMBER_OF_FRAMES,
                        &mut n as *mut c_int as *mut c_void,
                        &mut size,
                    );
                    n.max(0) as u64
                });
                if is_file {
                    let speed =
                        if fps > 0.0 { (fps / mode.fps.max(1) as f64) as f32 } else { PLAYBACK_MANUAL };
                    let p = &speed as *const f32 as *const c_void;
                    if oniDeviceSetProperty(device, DEVICE_PLAYBACK_SPEED, p, 4) != STATUS_OK {
                        let e = extended_error();
                        close(device, stream);
                        return Err(fail(format!("its playback speed could not be set{e}")));
                    }
                }
                if oniStreamStart(stream) != STATUS_OK {
                    let e = extended_error();
                    close(device, stream);
                    return Err(fail(format!("its depth stream could not be started{e}")));
                }
                Ok(Self { device, stream, sensor, what, scale, recorded, delivered: 0, last_index: 0, fps })
            }
        }
    }

    impl DepthSource for OpenNi2Source {
        fn sensor(&self) -> Sensor {
            self.sensor
        }
        fn labels(&self) -> Option<JointLayout> {
            None
        }
        fn describe(&self) -> String {
            match self.recorded {
                Some(n) => format!(
                    "OpenNI2 recording {} ({n} frames, {}x{}, {})",
                    self.what,
                    self.sensor.width,
                    self.sensor.height,
                    if self.fps > 0.0 {
                        format!("at {} frames/s", self.fps)
                    } else {
                        "frame by frame".into()
                    }
                ),
                None => {
                    format!("OpenNI2 camera {} ({}x{})", self.what, self.sensor.width, self.sensor.height)
                }
            }
        }
        fn next(&mut self) -> Next {
            if self.recorded.is_some_and(|n| self.last_index >= n) {
                return Next::End;
            }
            loop {
                let mut which: c_int = -1;
                // SAFETY: the stream is open and started.
                let rc = unsafe { oniWaitForAnyStream(&mut self.stream, 1, &mut which, WAIT_MS) };
                match rc {
                    STATUS_OK => break,
                    // A camera may pause; a recording that stops delivering has ended.
                    STATUS_TIME_OUT if self.recorded.is_none() => continue,
                    _ => return Next::End,
                }
            }
            let t0 = Instant::now();
            let mut frame: *mut Frame = std::ptr::null_mut();
            // SAFETY: a frame is ready; OpenNI2 hands out a frame we release below.
            if unsafe { oniStreamReadFrame(self.stream, &mut frame) } != STATUS_OK || frame.is_null() {
                return Next::End;
            }
            // SAFETY: the frame is valid until released; its data holds `height` rows of
            // `stride` bytes, each row `width` u16 pixels.
            let (index, depth) = unsafe {
                let f = &*frame;
                let (w, h) = (f.width.max(0) as usize, f.height.max(0) as usize);
                let stride = f.stride.max(0) as usize;
                let ok = (w, h) == (self.sensor.width, self.sensor.height)
                    && stride >= 2 * w
                    && f.data_size.max(0) as usize >= stride * h.saturating_sub(1) + 2 * w;
                let depth = ok.then(|| {
                    let bytes = std::slice::from_raw_parts(f.data as *const u8, f.data_size as usize);
                    let mut mm = Vec::with_capacity(w * h);
                    for row in 0..h {
                        let line = &bytes[row * stride..row * stride + 2 * w];
                        mm.extend(
                            line.chunks_exact(2)
                                .map(|p| u16::from_le_bytes([p[0], p[1]]) as f32 * self.scale),
                        );
                    }
                    DepthImage::from_mm(w, h, mm)
                });
                let index = f.frame_index.max(0) as u64;
                oniFrameRelease(frame);
                (index, depth)
            };
            self.last_index = self.last_index.max(index);
            let position = self.delivered;
            self.delivered += 1;
            match depth {
                Some(depth) => Next::Frame(DepthFrame {
                    index: position,
                    depth,
                    labels: None,
                    read_ms: t0.elapsed().as_secs_f64() * 1e3,
                }),
                None => Next::Unreadable {
                    index: position,
                    error: DataError::format(
                        std::path::Path::new(&self.what),
                        format!(
                            "frame {index} is not a {}x{} depth frame",
                            self.sensor.width, self.sensor.height
                        ),
                    ),
                },
            }
        }
        fn dropped(&self) -> u64 {
            // OpenNI2 keeps the newest frame of a stream: the indices a read skipped were
            // replaced before they were read.
            self.last_index.saturating_sub(self.delivered)
        }
    }

    impl Drop for OpenNi2Source {
        fn drop(&mut self) {
            // SAFETY: opened in `open`, closed once here.
            unsafe {
                oniStreamStop(self.stream);
                oniStreamDestroy(self.stream);
                oniDeviceClose(self.device);
                oniShutdown();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn u32_at(b: &[u8], at: usize) -> u32 {
        u32::from_le_bytes(b[at..at + 4].try_into().unwrap())
    }
    fn u64_at(b: &[u8], at: usize) -> u64 {
        u64::from_le_bytes(b[at..at + 8].try_into().unwrap())
    }

    /// (position, type, node, fields after the header, payload) of one record.
    type Record<'a> = (usize, u32, u32, &'a [u8], &'a [u8]);

    /// Every record of a file.
    fn records(b: &[u8]) -> Vec<Record<'_>> {
        let mut out = Vec::new();
        let mut at = 24;
        while at < b.len() {
            assert_eq!(u32_at(b, at), RECORD_MAGIC, "record at {at}");
            let (kind, node, fields, payload) = (
                u32_at(b, at + 4),
                u32_at(b, at + 8),
                u32_at(b, at + 12) as usize,
                u32_at(b, at + 16) as usize,
            );
            out.push((
                at,
                kind,
                node,
                &b[at + RECORD_HEADER..at + fields],
                &b[at + fields..at + fields + payload],
            ));
            at += fields + payload;
        }
        assert_eq!(at, b.len(), "the last record ends the file");
        out
    }

    fn property<'a>(recs: &[Record<'a>], name: &str) -> (u32, &'a [u8]) {
        recs.iter()
            .find_map(|&(_, kind, _, f, _)| {
                let len = u32_at(f, 0) as usize;
                (matches!(kind, INT_PROPERTY | GENERAL_PROPERTY) && &f[4..4 + len - 1] == name.as_bytes())
                    .then(|| (kind, &f[4 + len + 4..4 + len + 4 + u32_at(f, 4 + len) as usize]))
            })
            .unwrap_or_else(|| panic!("no property {name}"))
    }

    /// The layout OpenNI2's player reads: header, node, properties, frames chained by their
    /// undo positions and indexed by the seek table, the end record; the frames' pixels are
    /// the depths pushed, in whole mm.
    #[test]
    fn a_recording_has_the_records_openni2_reads() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rec.oni");
        let sensor = Sensor::of_dataset(handtree_core::Dataset::Nyu);
        let mut w = OniWriter::create(&path, &sensor, 30).unwrap();
        assert!(!path.exists(), "nothing at the path before the recording is finished");
        let frames: Vec<DepthImage> = (0..3)
            .map(|k| {
                DepthImage::from_mm(
                    640,
                    480,
                    (0..640 * 480).map(|p| ((p + 7 * k) % 900) as f32 + 0.4).collect(),
                )
            })
            .collect();
        for f in &frames {
            w.push(f).unwrap();
        }
        assert_eq!(w.frames(), 3);
        w.finish().unwrap();
        let b = std::fs::read(&path).unwrap();
        assert_eq!(&b[..4], b"NI10");
        assert_eq!(&b[4..12], &[1, 0, 1, 0, 0, 0, 0, 0], "format 1.0.1.0");
        assert_eq!(u32_at(&b, 20), 1, "one node");
        let recs = records(&b);
        let kinds: Vec<u32> = recs.iter().map(|r| r.1).collect();
        assert_eq!(kinds[0], NODE_ADDED);
        assert_eq!(&kinds[kinds.len() - 4..], &[NEW_DATA, NODE_REMOVED, SEEK_TABLE, END]);
        assert_eq!(kinds.iter().filter(|&&k| k == NEW_DATA).count(), 3);
        // The node: "Depth", a depth generator, uncompressed, 3 frames up to 2/30 s, its seek table.
        let node = recs[0].3;
        assert_eq!(&node[..10], &[6, 0, 0, 0, b'D', b'e', b'p', b't', b'h', 0]);
        assert_eq!((u32_at(node, 10), u32_at(node, 14), u32_at(node, 18)), (NODE_TYPE_DEPTH, CODEC_NONE, 3));
        assert_eq!((u64_at(node, 22), u64_at(node, 30)), (0, 66_666));
        let seek = u64_at(node, 38) as usize;
        let table = recs.iter().find(|r| r.0 == seek).expect("a record at the seek table's position");
        assert_eq!(table.1, SEEK_TABLE);
        assert_eq!(table.4.len(), 4 * 20, "an empty entry, then one per frame");
        let (_, mode) = property(&recs, "xnMapOutputMode");
        assert_eq!((u32_at(mode, 0), u32_at(mode, 4), u32_at(mode, 8)), (640, 480, 30));
        let (kind, format) = property(&recs, "oniPixelFormat");
        assert_eq!((kind, u64_at(format, 0)), (INT_PROPERTY, PIXEL_FORMAT_DEPTH_1_MM as u64));
        let (_, fov) = property(&recs, "xnFOV");
        let hfov = f64::from_le_bytes(fov[..8].try_into().unwrap());
        assert!((hfov - 2.0 * (320.0 / sensor.fx.abs()).atan()).abs() < 1e-12);
        let mut undo = 0;
        for (k, frame) in frames.iter().enumerate() {
            let entry = &table.4[20 * (k + 1)..20 * (k + 2)];
            let at = u64_at(entry, 12) as usize;
            let rec = recs.iter().find(|r| r.0 == at).unwrap();
            assert_eq!(rec.1, NEW_DATA);
            assert_eq!(u64_at(&b, at + 20), undo, "frame {k} undoes to the previous frame");
            undo = at as u64;
            assert_eq!((u64_at(rec.3, 0), u32_at(rec.3, 8)), (u64_at(entry, 0), k as u32 + 1));
            let px: Vec<f32> =
                rec.4.chunks_exact(2).map(|p| u16::from_le_bytes([p[0], p[1]]) as f32).collect();
            let want: Vec<f32> = frame.pixels().iter().map(|v| v.round()).collect();
            assert_eq!(px, want, "frame {k}");
        }
    }

    #[test]
    fn bad_frames_are_refused_and_an_unfinished_recording_leaves_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rec.oni");
        let sensor = Sensor::of_dataset(handtree_core::Dataset::Nyu);
        assert!(OniWriter::create(&path, &sensor, 0).unwrap_err().to_string().contains("frames/s"));
        let mut w = OniWriter::create(&path, &sensor, 30).unwrap();
        let e = w.push(&DepthImage::from_mm(320, 240, vec![0.0; 320 * 240])).unwrap_err().to_string();
        assert!(e.contains("frame 1 is 320x240"), "{e}");
        let mut nan = vec![500.0; 640 * 480];
        nan[9] = f32::NAN;
        let e = w.push(&DepthImage::from_mm(640, 480, nan)).unwrap_err().to_string();
        assert!(e.contains("rec.oni") && e.contains("NaN"), "{e}");
        assert!(w.finish().unwrap_err().to_string().contains("at least one frame"));
        let mut w = OniWriter::create(&path, &sensor, 30).unwrap();
        w.push(&DepthImage::from_mm(640, 480, vec![500.0; 640 * 480])).unwrap();
        drop(w);
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0, "no file, no partial file");
    }
}
