//! Intel RealSense cameras and their recordings (`.bag`, `.db3`) as a live [`DepthSource`]
//! (cargo feature `realsense`), through librealsense2's C API loaded at run time.
//!
//! librealsense2 is not in Debian (Intel ships it in its own apt repository, or it is built
//! from source), and the `realsense-sys` crate fails to build without it, so nothing is linked:
//! the library is opened when a RealSense source is, from `HANDTREE_REALSENSE_LIB` (a
//! `librealsense2.so`, or the module below), else the system's `librealsense2.so`, else PyPI's
//! `pyrealsense2` in the workspace's `.venv`, whose Python module carries librealsense
//! statically and exports its C API (libpython is loaded first for the module's Python
//! symbols). The last is how the tests run it without a camera: `scripts/
//! write_realsense_recording.py` records frames through librealsense's software device, and
//! this source plays the recording as realsense-viewer's recordings play.

use std::ffi::{CStr, CString, c_char, c_float, c_int, c_uint, c_void};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Instant;

use handtree_core::{DepthImage, JointLayout};
use libloading::os::unix::{Library, RTLD_GLOBAL, RTLD_LOCAL, RTLD_NOW};

use crate::depth_source::{DepthFrame, DepthSource, Next, Sensor};
use crate::error::DataError;

/// `RS2_STREAM_DEPTH`.
const STREAM_DEPTH: c_int = 1;
/// `RS2_FORMAT_Z16`.
const FORMAT_Z16: c_int = 1;
/// How long `next` waits for a camera's frame before asking again (ms).
const WAIT_MS: c_uint = 2000;

type ErrSlot = *mut *mut c_void;

/// `rs2_intrinsics` (rs_types.h).
#[repr(C)]
#[derive(Default, Clone, Copy)]
struct Intrinsics {
    width: c_int,
    height: c_int,
    ppx: c_float,
    ppy: c_float,
    fx: c_float,
    fy: c_float,
    model: c_int,
    coeffs: [c_float; 5],
}

/// The part of librealsense2's C API the source calls.
struct Api {
    _lib: Library,
    get_api_version: unsafe extern "C" fn(ErrSlot) -> c_int,
    get_error_message: unsafe extern "C" fn(*const c_void) -> *const c_char,
    free_error: unsafe extern "C" fn(*mut c_void),
    create_context: unsafe extern "C" fn(c_int, ErrSlot) -> *mut c_void,
    delete_context: unsafe extern "C" fn(*mut c_void),
    create_pipeline: unsafe extern "C" fn(*mut c_void, ErrSlot) -> *mut c_void,
    delete_pipeline: unsafe extern "C" fn(*mut c_void),
    create_config: unsafe extern "C" fn(ErrSlot) -> *mut c_void,
    delete_config: unsafe extern "C" fn(*mut c_void),
    config_enable_stream:
        unsafe extern "C" fn(*mut c_void, c_int, c_int, c_int, c_int, c_int, c_int, ErrSlot),
    config_enable_device: unsafe extern "C" fn(*mut c_void, *const c_char, ErrSlot),
    config_enable_device_from_file_repeat_option:
        unsafe extern "C" fn(*mut c_void, *const c_char, c_int, ErrSlot),
    pipeline_start_with_config: unsafe extern "C" fn(*mut c_void, *mut c_void, ErrSlot) -> *mut c_void,
    pipeline_stop: unsafe extern "C" fn(*mut c_void, ErrSlot),
    delete_pipeline_profile: unsafe extern "C" fn(*mut c_void),
    pipeline_profile_get_device: unsafe extern "C" fn(*mut c_void, ErrSlot) -> *mut c_void,
    pipeline_profile_get_streams: unsafe extern "C" fn(*mut c_void, ErrSlot) -> *mut c_void,
    get_stream_profiles_count: unsafe extern "C" fn(*const c_void, ErrSlot) -> c_int,
    get_stream_profile: unsafe extern "C" fn(*const c_void, c_int, ErrSlot) -> *const c_void,
    delete_stream_profiles_list: unsafe extern "C" fn(*mut c_void),
    get_stream_profile_data: unsafe extern "C" fn(
        *const c_void,
        *mut c_int,
        *mut c_int,
        *mut c_int,
        *mut c_int,
        *mut c_int,
        ErrSlot,
    ),
    get_video_stream_intrinsics: unsafe extern "C" fn(*const c_void, *mut Intrinsics, ErrSlot),
    delete_device: unsafe extern "C" fn(*mut c_void),
    playback_device_set_real_time: unsafe extern "C" fn(*const c_void, c_int, ErrSlot),
    pipeline_try_wait_for_frames:
        unsafe extern "C" fn(*mut c_void, *mut *mut c_void, c_uint, ErrSlot) -> c_int,
    embedded_frames_count: unsafe extern "C" fn(*mut c_void, ErrSlot) -> c_int,
    extract_frame: unsafe extern "C" fn(*mut c_void, c_int, ErrSlot) -> *mut c_void,
    release_frame: unsafe extern "C" fn(*mut c_void),
    get_frame_stream_profile: unsafe extern "C" fn(*const c_void, ErrSlot) -> *const c_void,
    get_frame_width: unsafe extern "C" fn(*const c_void, ErrSlot) -> c_int,
    get_frame_height: unsafe extern "C" fn(*const c_void, ErrSlot) -> c_int,
    get_frame_stride_in_bytes: unsafe extern "C" fn(*const c_void, ErrSlot) -> c_int,
    get_frame_data: unsafe extern "C" fn(*const c_void, ErrSlot) -> *const c_void,
    get_frame_number: unsafe extern "C" fn(*const c_void, ErrSlot) -> u64,
    depth_frame_get_units: unsafe extern "C" fn(*const c_void, ErrSlot) -> c_float,
}

/// Where librealsense2 is looked for, in order (see the module's documentation).
fn candidates() -> Vec<PathBuf> {
    let mut c = Vec::new();
    if let Some(p) = std::env::var_os("HANDTREE_REALSENSE_LIB") {
        c.push(PathBuf::from(p));
        return c;
    }
    c.push(PathBuf::from("librealsense2.so.2"));
    c.push(PathBuf::from("librealsense2.so"));
    // The workspace's .venv (LIBTORCH is .venv/libtorch at build time).
    if let Some(venv) = option_env!("LIBTORCH").map(Path::new).and_then(Path::parent) {
        if let Ok(libs) = std::fs::read_dir(venv.join("lib")) {
            for lib in libs.flatten() {
                let module = lib.path().join("site-packages/pyrealsense2");
                if let Ok(files) = std::fs::read_dir(&module) {
                    c.extend(files.flatten().map(|f| f.path()).filter(|p| {
                        p.file_name()
                            .and_then(|n| n.to_str())
                            .is_some_and(|n| n.starts_with("pyrealsense2.cpython-") && n.ends_with(".so"))
                    }));
                }
            }
        }
    }
    c
}

/// For a Python extension module (`pyrealsense2.cpython-311-...so`), its libpython
/// (`libpython3.11.so.1.0`), loaded globally first so that the module's Python symbols resolve.
fn load_python_for(module: &Path) -> Result<Option<Library>, String> {
    let Some(tag) = module
        .file_name()
        .and_then(|n| n.to_str())
        .and_then(|n| n.strip_prefix("pyrealsense2.cpython-"))
        .and_then(|n| n.split('-').next())
    else {
        return Ok(None);
    };
    let (major, minor) = tag.split_at(1);
    let name = format!("libpython{major}.{minor}.so.1.0");
    // SAFETY: loading a shared library runs its initialisers; libpython's do not start Python.
    unsafe { Library::open(Some(&name), RTLD_NOW | RTLD_GLOBAL) }
        .map(Some)
        .map_err(|e| format!("{}: needs {name}: {e}", module.display()))
}

fn load() -> Result<Api, String> {
    let mut tried = Vec::new();
    for path in candidates() {
        let python = match load_python_for(&path) {
            Ok(p) => p,
            Err(e) => {
                tried.push(e);
                continue;
            }
        };
        // SAFETY: as above; librealsense's initialisers register its backends only.
        let lib = match unsafe { Library::open(Some(&path), RTLD_NOW | RTLD_LOCAL) } {
            Ok(lib) => lib,
            Err(e) => {
                tried.push(format!("{}: {e}", path.display()));
                continue;
            }
        };
        // libpython stays loaded for the process (the module refers to it).
        std::mem::forget(python);
        return bind(lib).map_err(|e| format!("{}: {e}", path.display()));
    }
    Err(format!(
        "librealsense2 not found (set HANDTREE_REALSENSE_LIB, install librealsense2, or `pip install pyrealsense2` into .venv); tried: {}",
        tried.join("; ")
    ))
}

fn bind(lib: Library) -> Result<Api, libloading::Error> {
    macro_rules! sym {
        ($name:literal) => {
            // SAFETY: the field's type is the C declaration of the symbol (rs_*.h).
            unsafe { *lib.get(concat!($name, "\0").as_bytes())? }
        };
    }
    Ok(Api {
        get_api_version: sym!("rs2_get_api_version"),
        get_error_message: sym!("rs2_get_error_message"),
        free_error: sym!("rs2_free_error"),
        create_context: sym!("rs2_create_context"),
        delete_context: sym!("rs2_delete_context"),
        create_pipeline: sym!("rs2_create_pipeline"),
        delete_pipeline: sym!("rs2_delete_pipeline"),
        create_config: sym!("rs2_create_config"),
        delete_config: sym!("rs2_delete_config"),
        config_enable_stream: sym!("rs2_config_enable_stream"),
        config_enable_device: sym!("rs2_config_enable_device"),
        config_enable_device_from_file_repeat_option: sym!(
            "rs2_config_enable_device_from_file_repeat_option"
        ),
        pipeline_start_with_config: sym!("rs2_pipeline_start_with_config"),
        pipeline_stop: sym!("rs2_pipeline_stop"),
        delete_pipeline_profile: sym!("rs2_delete_pipeline_profile"),
        pipeline_profile_get_device: sym!("rs2_pipeline_profile_get_device"),
        pipeline_profile_get_streams: sym!("rs2_pipeline_profile_get_streams"),
        get_stream_profiles_count: sym!("rs2_get_stream_profiles_count"),
        get_stream_profile: sym!("rs2_get_stream_profile"),
        delete_stream_profiles_list: sym!("rs2_delete_stream_profiles_list"),
        get_stream_profile_data: sym!("rs2_get_stream_profile_data"),
        get_video_stream_intrinsics: sym!("rs2_get_video_stream_intrinsics"),
        delete_device: sym!("rs2_delete_device"),
        playback_device_set_real_time: sym!("rs2_playback_device_set_real_time"),
        pipeline_try_wait_for_frames: sym!("rs2_pipeline_try_wait_for_frames"),
        embedded_frames_count: sym!("rs2_embedded_frames_count"),
        extract_frame: sym!("rs2_extract_frame"),
        release_frame: sym!("rs2_release_frame"),
        get_frame_stream_profile: sym!("rs2_get_frame_stream_profile"),
        get_frame_width: sym!("rs2_get_frame_width"),
        get_frame_height: sym!("rs2_get_frame_height"),
        get_frame_stride_in_bytes: sym!("rs2_get_frame_stride_in_bytes"),
        get_frame_data: sym!("rs2_get_frame_data"),
        get_frame_number: sym!("rs2_get_frame_number"),
        depth_frame_get_units: sym!("rs2_depth_frame_get_units"),
        _lib: lib,
    })
}

/// The process's librealsense2, loaded once.
fn api() -> Result<&'static Api, String> {
    static API: OnceLock<Result<Api, String>> = OnceLock::new();
    API.get_or_init(load).as_ref().map_err(Clone::clone)
}

/// Runs one API call with an error slot; librealsense's message on failure.
fn call<T>(api: &Api, f: impl FnOnce(ErrSlot) -> T) -> Result<T, String> {
    let mut e: *mut c_void = std::ptr::null_mut();
    let v = f(&mut e);
    if e.is_null() {
        return Ok(v);
    }
    // SAFETY: a non-null error is librealsense's, with a NUL-terminated message; freed once.
    let msg = unsafe {
        let m = (api.get_error_message)(e);
        let s = if m.is_null() { String::new() } else { CStr::from_ptr(m).to_string_lossy().into_owned() };
        (api.free_error)(e);
        s
    };
    Err(msg)
}

/// The stream type and pixel format of a stream profile.
fn stream_of(api: &Api, profile: *const c_void) -> Result<(c_int, c_int), String> {
    let (mut stream, mut format, mut index, mut uid, mut rate) = (0, 0, 0, 0, 0);
    // SAFETY: `profile` is a live stream profile; the outputs are plain ints.
    call(api, |e| unsafe {
        (api.get_stream_profile_data)(profile, &mut stream, &mut format, &mut index, &mut uid, &mut rate, e)
    })?;
    Ok((stream, format))
}

/// A RealSense camera, or a recording played as one; frames in mm.
pub struct RealSenseSource {
    api: &'static Api,
    context: *mut c_void,
    pipeline: *mut c_void,
    profile: *mut c_void,
    sensor: Sensor,
    what: String,
    recording: bool,
    delivered: u64,
    last_number: u64,
}

// SAFETY: librealsense's handles are used from one thread at a time: the source is moved
// between threads, never shared (every call takes `&mut self` or ends in `drop`).
unsafe impl Send for RealSenseSource {}

impl RealSenseSource {
    /// Opens a recording (`target` an existing `.bag` / `.db3` file), a camera by serial
    /// number, or the first camera (`None`), and starts its Z16 depth stream. Frames are
    /// described by `sensor`, by default the stream's own intrinsics with v pointing up as in
    /// the training data (fy negated, as the MSRA camera is). A recording plays at its recorded
    /// rate, or with `fps` 0 frame by frame (librealsense's non-real-time playback: every frame,
    /// each when the consumer asks).
    pub fn open(target: Option<&str>, sensor: Option<Sensor>, fps: f64) -> Result<Self, DataError> {
        let what = target.map_or_else(|| "realsense".to_string(), str::to_string);
        let fail = |msg: String| DataError::format(Path::new(&what), msg);
        let api = api().map_err(&fail)?;
        let recording = target.is_some_and(|t| Path::new(t).is_file());
        let c_target =
            target.map(|t| CString::new(t).map_err(|_| fail("a name with a NUL byte".into()))).transpose()?;
        // SAFETY: librealsense calls on handles it returned; each is released once, in `drop`
        // or on the failure path through `Self` (fields null until made).
        unsafe {
            let version = call(api, |e| (api.get_api_version)(e)).map_err(&fail)?;
            let context = call(api, |e| (api.create_context)(version, e)).map_err(&fail)?;
            let mut s = Self {
                api,
                context,
                pipeline: std::ptr::null_mut(),
                profile: std::ptr::null_mut(),
                sensor: Sensor::of_dataset(handtree_core::Dataset::Nyu),
                what: what.clone(),
                recording,
                delivered: 0,
                last_number: 0,
            };
            s.pipeline = call(api, |e| (api.create_pipeline)(context, e)).map_err(&fail)?;
            let config = call(api, |e| (api.create_config)(e)).map_err(&fail)?;
            let started = (|| {
                if let Some(t) = &c_target {
                    if recording {
                        call(api, |e| {
                            (api.config_enable_device_from_file_repeat_option)(config, t.as_ptr(), 0, e)
                        })?;
                    } else {
                        call(api, |e| (api.config_enable_device)(config, t.as_ptr(), e))?;
                    }
                }
                call(api, |e| (api.config_enable_stream)(config, STREAM_DEPTH, -1, 0, 0, FORMAT_Z16, 0, e))?;
                call(api, |e| (api.pipeline_start_with_config)(s.pipeline, config, e))
            })();
            (api.delete_config)(config);
            s.profile = started.map_err(|m| fail(format!("could not start its depth stream: {m}")))?;
            if recording && fps == 0.0 {
                let device = call(api, |e| (api.pipeline_profile_get_device)(s.profile, e)).map_err(&fail)?;
                let real_time = call(api, |e| (api.playback_device_set_real_time)(device, 0, e));
                (api.delete_device)(device);
                real_time.map_err(&fail)?;
            }
            let intrinsics = s.depth_intrinsics().map_err(&fail)?;
            let (width, height) = (intrinsics.width.max(0) as usize, intrinsics.height.max(0) as usize);
            let own = || {
                Some(Sensor {
                    fx: intrinsics.fx as f64,
                    fy: -(intrinsics.fy as f64),
                    cx: intrinsics.ppx as f64,
                    cy: intrinsics.ppy as f64,
                    width,
                    height,
                    depth_scale_mm: 1.0,
                })
            };
            s.sensor = Sensor::for_stream(sensor, width, height, own).map_err(&fail)?;
            Ok(s)
        }
    }

    /// The intrinsics of the started depth stream.
    fn depth_intrinsics(&self) -> Result<Intrinsics, String> {
        let api = self.api;
        // SAFETY: the profile is started; the list is released before returning.
        unsafe {
            let list = call(api, |e| (api.pipeline_profile_get_streams)(self.profile, e))?;
            let found = (|| {
                let n = call(api, |e| (api.get_stream_profiles_count)(list, e))?;
                for i in 0..n {
                    let p = call(api, |e| (api.get_stream_profile)(list, i, e))?;
                    let (stream, _) = stream_of(api, p)?;
                    if stream == STREAM_DEPTH {
                        let mut k = Intrinsics::default();
                        call(api, |e| (api.get_video_stream_intrinsics)(p, &mut k, e))?;
                        return Ok(k);
                    }
                }
                Err("no depth stream".to_string())
            })();
            (api.delete_stream_profiles_list)(list);
            found
        }
    }

    /// The depth frame of a frame set (released by the caller), or null.
    unsafe fn depth_of(&self, set: *mut c_void) -> *mut c_void {
        let api = self.api;
        // SAFETY: `set` is a live frame set; extracted frames are new references.
        unsafe {
            let n = call(api, |e| (api.embedded_frames_count)(set, e)).unwrap_or(0);
            for i in 0..n {
                let Ok(f) = call(api, |e| (api.extract_frame)(set, i, e)) else { continue };
                let p = call(api, |e| (api.get_frame_stream_profile)(f, e)).unwrap_or(std::ptr::null());
                let ok = !p.is_null() && stream_of(api, p).is_ok_and(|k| k == (STREAM_DEPTH, FORMAT_Z16));
                if ok {
                    return f;
                }
                (api.release_frame)(f);
            }
            std::ptr::null_mut()
        }
    }
}

impl DepthSource for RealSenseSource {
    fn sensor(&self) -> Sensor {
        self.sensor
    }
    fn labels(&self) -> Option<JointLayout> {
        None
    }
    fn describe(&self) -> String {
        let kind = if self.recording { "recording" } else { "camera" };
        format!(
            "RealSense {kind} {} ({}x{}, fx {:.1})",
            self.what, self.sensor.width, self.sensor.height, self.sensor.fx
        )
    }
    fn next(&mut self) -> Next {
        let api = self.api;
        let set = loop {
            let mut set: *mut c_void = std::ptr::null_mut();
            // SAFETY: the pipeline is started.
            let got = call(api, |e| unsafe {
                (api.pipeline_try_wait_for_frames)(self.pipeline, &mut set, WAIT_MS, e)
            });
            match got {
                Ok(1) if !set.is_null() => break set,
                // A camera may pause; a recording that stops delivering has ended.
                Ok(_) if !self.recording => continue,
                _ => return Next::End,
            }
        };
        let t0 = Instant::now();
        let position = self.delivered;
        self.delivered += 1;
        // SAFETY: `set` is a live frame set, released here; the depth frame's data holds
        // `height` rows of `stride` bytes of u16, valid until it is released.
        let depth = unsafe {
            let f = self.depth_of(set);
            (api.release_frame)(set);
            if f.is_null() {
                None
            } else {
                let frame = (|| {
                    let w = call(api, |e| (api.get_frame_width)(f, e))?.max(0) as usize;
                    let h = call(api, |e| (api.get_frame_height)(f, e))?.max(0) as usize;
                    let stride = call(api, |e| (api.get_frame_stride_in_bytes)(f, e))?.max(0) as usize;
                    let units = call(api, |e| (api.depth_frame_get_units)(f, e))?;
                    let number = call(api, |e| (api.get_frame_number)(f, e))?;
                    let data = call(api, |e| (api.get_frame_data)(f, e))? as *const u8;
                    if (w, h) != (self.sensor.width, self.sensor.height) || stride < 2 * w || data.is_null() {
                        return Err(format!(
                            "a {w}x{h} frame in a {}x{} stream",
                            self.sensor.width, self.sensor.height
                        ));
                    }
                    let bytes = std::slice::from_raw_parts(data, stride * h);
                    let mm_per_unit = units * 1000.0;
                    let mut mm = Vec::with_capacity(w * h);
                    for row in bytes.chunks_exact(stride) {
                        mm.extend(
                            row[..2 * w]
                                .chunks_exact(2)
                                .map(|p| u16::from_le_bytes([p[0], p[1]]) as f32 * mm_per_unit),
                        );
                    }
                    Ok((number, DepthImage::from_mm(w, h, mm)))
                })();
                (api.release_frame)(f);
                Some(frame)
            }
        };
        match depth {
            Some(Ok((number, depth))) => {
                self.last_number = self.last_number.max(number);
                Next::Frame(DepthFrame {
                    index: position,
                    depth,
                    labels: None,
                    read_ms: t0.elapsed().as_secs_f64() * 1e3,
                })
            }
            Some(Err(m)) => {
                Next::Unreadable { index: position, error: DataError::format(Path::new(&self.what), m) }
            }
            None => Next::Unreadable {
                index: position,
                error: DataError::format(Path::new(&self.what), "a frame set without a Z16 depth frame"),
            },
        }
    }
    fn dropped(&self) -> u64 {
        // Frame numbers a read skipped were replaced before they were read.
        self.last_number.saturating_sub(self.delivered)
    }
}

impl Drop for RealSenseSource {
    fn drop(&mut self) {
        let api = self.api;
        // SAFETY: each handle made in `open` is released once, in reverse order.
        unsafe {
            if !self.profile.is_null() {
                let _ = call(api, |e| (api.pipeline_stop)(self.pipeline, e));
                (api.delete_pipeline_profile)(self.profile);
            }
            if !self.pipeline.is_null() {
                (api.delete_pipeline)(self.pipeline);
            }
            (api.delete_context)(self.context);
        }
    }
}
