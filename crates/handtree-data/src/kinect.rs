//! Kinect v1 (the NYU dataset's camera) as a live [`DepthSource`], through libfreenect (cargo
//! feature `libfreenect`; Debian's `libfreenect-dev`). The same binary replays a recording made
//! by libfreenect's `fakenect-record` when run against the fakenect library (Debian installs it
//! in `/usr/lib/<arch>/fakenect`; `LD_LIBRARY_PATH` selects it, `FAKENECT_PATH` names the
//! recording), which is how the tests drive it without a camera.
//!
//! Depth is read in the sensor's raw 11-bit disparity mode (the one mode fakenect 0.5 replays
//! and every Kinect v1 has) and converted to mm by [`kinect_raw_to_mm`]. The conversion and the
//! writer of fakenect recordings ([`write_fakenect_frame`]) are always built.

use std::io::Write as _;
use std::path::Path;

use handtree_core::DepthImage;

use crate::error::DataError;

/// Kinect v1 depth frame size (pixels).
pub const KINECT_WIDTH: usize = 640;
/// See [`KINECT_WIDTH`].
pub const KINECT_HEIGHT: usize = 480;
/// The raw value of a pixel without a reading.
pub const KINECT_NO_READING: u16 = 2047;

/// Whole mm of a raw 11-bit Kinect v1 disparity (0 for no reading): Magnenat's fit
/// `123.6 tan(raw / 2842.5 + 1.1863)` mm, accurate to a few mm over the 0.5-4 m range the
/// camera sees hands in, rounded as NYU's frames (the same camera) store depth.
pub fn kinect_raw_to_mm(raw: u16) -> f32 {
    if raw >= KINECT_NO_READING {
        return 0.0;
    }
    let mm = 123.6 * (raw as f64 / 2842.5 + 1.1863).tan();
    if mm > 0.0 && mm < 10_000.0 { mm.round() as f32 } else { 0.0 }
}

/// The raw disparity whose depth is nearest `mm` (the inverse of [`kinect_raw_to_mm`]; 0 mm and
/// depths out of the camera's range give [`KINECT_NO_READING`]).
pub fn mm_to_kinect_raw(mm: f32) -> u16 {
    if mm.is_nan() || mm <= 0.0 {
        return KINECT_NO_READING;
    }
    let raw = ((mm as f64 / 123.6).atan() - 1.1863) * 2842.5;
    if (0.0..KINECT_NO_READING as f64).contains(&raw) { raw.round() as u16 } else { KINECT_NO_READING }
}

/// Appends one depth frame to a fakenect recording in `dir` (as `fakenect-record` writes them):
/// `d-<seconds>-<timestamp>.pgm` (a one-line PGM header, then 640x480 raw 11-bit values,
/// native-endian u16) and its line in `INDEX.txt`. `depth` must be 640x480 (mm); `seconds` is
/// the time the frame was taken, which the replay reproduces.
pub fn write_fakenect_frame(
    dir: &Path,
    depth: &DepthImage,
    seconds: f64,
    timestamp: u32,
) -> Result<(), DataError> {
    if depth.width() != KINECT_WIDTH || depth.height() != KINECT_HEIGHT {
        return Err(DataError::format(
            dir,
            format!(
                "a Kinect frame is {KINECT_WIDTH}x{KINECT_HEIGHT}, not {}x{}",
                depth.width(),
                depth.height()
            ),
        ));
    }
    std::fs::create_dir_all(dir).map_err(|e| DataError::io(dir, e))?;
    let name = format!("d-{seconds:.6}-{timestamp}.pgm");
    let mut bytes = format!("P5 {KINECT_WIDTH} {KINECT_HEIGHT} 65535\n").into_bytes();
    for &mm in depth.pixels() {
        bytes.extend_from_slice(&mm_to_kinect_raw(mm).to_ne_bytes());
    }
    let path = dir.join(&name);
    handtree_core::write_atomic(&path, &bytes).map_err(|e| DataError::io(&path, e))?;
    let index = dir.join("INDEX.txt");
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&index)
        .map_err(|e| DataError::io(&index, e))?;
    writeln!(f, "{name}").map_err(|e| DataError::io(&index, e))
}

#[cfg(feature = "libfreenect")]
pub use device::KinectSource;

#[cfg(feature = "libfreenect")]
mod device {
    use std::ffi::{c_int, c_void};
    use std::time::Instant;

    use handtree_core::{DepthImage, JointLayout};

    use super::{KINECT_HEIGHT, KINECT_WIDTH, kinect_raw_to_mm};
    use crate::depth_source::{DepthFrame, DepthSource, Next, Sensor};
    use crate::error::DataError;

    /// `freenect_frame_mode` (libfreenect.h), passed by value.
    #[repr(C)]
    #[derive(Clone, Copy)]
    struct FrameMode {
        reserved: u32,
        resolution: c_int,
        format: i32,
        bytes: i32,
        width: i16,
        height: i16,
        data_bits_per_pixel: i8,
        padding_bits_per_pixel: i8,
        framerate: i8,
        is_valid: i8,
    }

    const RESOLUTION_MEDIUM: c_int = 1;
    const DEPTH_11BIT: c_int = 0;
    const DEVICE_CAMERA: c_int = 0x02;

    type DepthCallback = extern "C" fn(dev: *mut c_void, depth: *mut c_void, timestamp: u32);

    #[link(name = "freenect")]
    unsafe extern "C" {
        fn freenect_init(ctx: *mut *mut c_void, usb_ctx: *mut c_void) -> c_int;
        fn freenect_shutdown(ctx: *mut c_void) -> c_int;
        fn freenect_num_devices(ctx: *mut c_void) -> c_int;
        fn freenect_select_subdevices(ctx: *mut c_void, subdevs: c_int);
        fn freenect_open_device(ctx: *mut c_void, dev: *mut *mut c_void, index: c_int) -> c_int;
        fn freenect_close_device(dev: *mut c_void) -> c_int;
        fn freenect_set_user(dev: *mut c_void, user: *mut c_void);
        fn freenect_get_user(dev: *mut c_void) -> *mut c_void;
        fn freenect_set_depth_callback(dev: *mut c_void, cb: DepthCallback);
        fn freenect_find_depth_mode(res: c_int, fmt: c_int) -> FrameMode;
        fn freenect_set_depth_mode(dev: *mut c_void, mode: FrameMode) -> c_int;
        fn freenect_start_depth(dev: *mut c_void) -> c_int;
        fn freenect_stop_depth(dev: *mut c_void) -> c_int;
        fn freenect_process_events(ctx: *mut c_void) -> c_int;
    }

    /// Where the callback leaves the newest frame (raw values) for [`KinectSource::next`].
    #[derive(Default)]
    struct Slot {
        raw: Vec<u16>,
        fresh: bool,
        frames: u64,
    }

    extern "C" fn on_depth(dev: *mut c_void, depth: *mut c_void, _timestamp: u32) {
        // SAFETY: the user pointer is the source's boxed slot, set before depth was started and
        // valid until the device is closed; the callback runs inside `freenect_process_events`,
        // called only by `next`, which holds the source mutably. The buffer holds one 640x480
        // frame of u16 (the 11-bit mode set at open).
        unsafe {
            let slot = &mut *(freenect_get_user(dev) as *mut Slot);
            let src = std::slice::from_raw_parts(depth as *const u16, KINECT_WIDTH * KINECT_HEIGHT);
            slot.raw.clear();
            slot.raw.extend_from_slice(src);
            slot.fresh = true;
            slot.frames += 1;
        }
    }

    /// A Kinect v1 (or a fakenect recording) through libfreenect; frames in mm.
    pub struct KinectSource {
        ctx: *mut c_void,
        dev: *mut c_void,
        slot: Box<Slot>,
        sensor: Sensor,
        index: i32,
        delivered: u64,
    }

    // SAFETY: libfreenect's context and device are used from one thread at a time: the source is
    // moved between threads, never shared (every call takes `&mut self` or ends in `drop`).
    unsafe impl Send for KinectSource {}

    impl KinectSource {
        /// Opens device `index` (0: the first Kinect) in its 11-bit depth mode and starts its
        /// depth stream; frames are described by `sensor` (default: NYU's Kinect v1 intrinsics,
        /// the camera the NYU-trained and synthetic models expect).
        pub fn open(index: i32, sensor: Option<Sensor>) -> Result<Self, DataError> {
            let what = format!("kinect:{index}");
            let fail = |msg: String| DataError::format(std::path::Path::new(&what), msg);
            let nyu = || Some(Sensor::of_dataset(handtree_core::Dataset::Nyu));
            let sensor = Sensor::for_stream(sensor, KINECT_WIDTH, KINECT_HEIGHT, nyu).map_err(&fail)?;
            let mut ctx = std::ptr::null_mut();
            // SAFETY: plain libfreenect calls on pointers it returned; each failure path undoes
            // what succeeded before it.
            unsafe {
                if freenect_init(&mut ctx, std::ptr::null_mut()) < 0 || ctx.is_null() {
                    return Err(fail("libfreenect could not start (libusb)".into()));
                }
                let count = freenect_num_devices(ctx);
                if index < 0 || index >= count {
                    freenect_shutdown(ctx);
                    return Err(fail(format!("no Kinect {index}: libfreenect finds {count}")));
                }
                freenect_select_subdevices(ctx, DEVICE_CAMERA);
                let mut dev = std::ptr::null_mut();
                if freenect_open_device(ctx, &mut dev, index) < 0 || dev.is_null() {
                    freenect_shutdown(ctx);
                    return Err(fail(format!(
                        "Kinect {index} could not be opened (in use, or no permission on its USB device?)"
                    )));
                }
                let mut slot = Box::<Slot>::default();
                freenect_set_user(dev, &mut *slot as *mut Slot as *mut c_void);
                freenect_set_depth_callback(dev, on_depth);
                let mode = freenect_find_depth_mode(RESOLUTION_MEDIUM, DEPTH_11BIT);
                if mode.is_valid == 0
                    || freenect_set_depth_mode(dev, mode) < 0
                    || freenect_start_depth(dev) < 0
                {
                    freenect_close_device(dev);
                    freenect_shutdown(ctx);
                    return Err(fail("the 640x480 11-bit depth stream could not be started".into()));
                }
                Ok(Self { ctx, dev, slot, sensor, index, delivered: 0 })
            }
        }
    }

    impl DepthSource for KinectSource {
        fn sensor(&self) -> Sensor {
            self.sensor
        }
        fn labels(&self) -> Option<JointLayout> {
            None
        }
        fn describe(&self) -> String {
            format!("Kinect {} through libfreenect (640x480, 11-bit depth)", self.index)
        }
        fn next(&mut self) -> Next {
            loop {
                // SAFETY: the context is open; the callback writes the boxed slot (see on_depth).
                let rc = unsafe { freenect_process_events(self.ctx) };
                if rc < 0 {
                    // The camera was unplugged, or a recording has ended.
                    return Next::End;
                }
                if self.slot.fresh {
                    self.slot.fresh = false;
                    let t0 = Instant::now();
                    let mm = self.slot.raw.iter().map(|&r| kinect_raw_to_mm(r)).collect();
                    let index = self.delivered;
                    self.delivered += 1;
                    let depth = DepthImage::from_mm(KINECT_WIDTH, KINECT_HEIGHT, mm);
                    let read_ms = t0.elapsed().as_secs_f64() * 1e3;
                    return Next::Frame(DepthFrame { index, depth, labels: None, read_ms });
                }
            }
        }
        fn dropped(&self) -> u64 {
            // The driver keeps only the newest frame: frames that arrived while the consumer was
            // busy replaced each other in the slot.
            self.slot.frames.saturating_sub(self.delivered)
        }
    }

    impl Drop for KinectSource {
        fn drop(&mut self) {
            // SAFETY: opened in `open`, closed once here.
            unsafe {
                freenect_stop_depth(self.dev);
                freenect_close_device(self.dev);
                freenect_shutdown(self.ctx);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raw_disparity_and_mm_convert_both_ways() {
        assert_eq!(kinect_raw_to_mm(KINECT_NO_READING), 0.0);
        assert_eq!(mm_to_kinect_raw(0.0), KINECT_NO_READING);
        assert_eq!(mm_to_kinect_raw(f32::NAN), KINECT_NO_READING);
        // The fit's near end: raw 0 is 123.6 tan(1.1863) = 305 mm.
        assert_eq!(kinect_raw_to_mm(0), 305.0);
        for mm in [500.0f32, 700.0, 900.0, 1500.0] {
            let back = kinect_raw_to_mm(mm_to_kinect_raw(mm));
            // One raw step is ~1 mm at 0.5 m and ~3 mm at 1 m.
            assert!((back - mm).abs() < 0.01 * mm, "{mm} -> {back}");
        }
        // Depth grows with the raw value.
        assert!(kinect_raw_to_mm(800) < kinect_raw_to_mm(900));
    }

    #[test]
    fn a_fakenect_recording_has_its_index_and_frames() {
        let dir = tempfile::tempdir().unwrap();
        let rec = dir.path().join("rec");
        let img = DepthImage::from_mm(640, 480, vec![700.0; 640 * 480]);
        write_fakenect_frame(&rec, &img, 10.0, 1).unwrap();
        write_fakenect_frame(&rec, &img, 10.033333, 2).unwrap();
        let index = std::fs::read_to_string(rec.join("INDEX.txt")).unwrap();
        assert_eq!(index, "d-10.000000-1.pgm\nd-10.033333-2.pgm\n");
        let bytes = std::fs::read(rec.join("d-10.000000-1.pgm")).unwrap();
        let header = b"P5 640 480 65535\n";
        assert_eq!(&bytes[..header.len()], header);
        assert_eq!(bytes.len(), header.len() + 640 * 480 * 2);
        let raw = u16::from_ne_bytes([bytes[header.len()], bytes[header.len() + 1]]);
        assert_eq!(raw, mm_to_kinect_raw(700.0));
        let small = DepthImage::from_mm(320, 240, vec![0.0; 320 * 240]);
        let e = write_fakenect_frame(&rec, &small, 11.0, 3).unwrap_err();
        assert!(e.to_string().contains("640x480"), "{e}");
    }
}
