//! Loading libtorch's CUDA backend on demand.
//!
//! The binary links `libtorch_cpu.so` only: the linker drops `libtorch_cuda.so` because nothing
//! calls its symbols, yet its static initialisers are what register CUDA with libtorch. Linking
//! it always would load ~500 MB of CUDA libraries on every start, CPU runs included, so it is
//! opened here, the first time a run asks for a GPU.

use std::ffi::{CStr, CString, c_char, c_int, c_void};
use std::sync::OnceLock;

unsafe extern "C" {
    fn dlopen(filename: *const c_char, flags: c_int) -> *mut c_void;
    fn dlerror() -> *const c_char;
}

const RTLD_NOW: c_int = 2;
const RTLD_GLOBAL: c_int = 0x100;

/// The libtorch `lib` folder this crate was linked against (set by build.rs).
const LIBTORCH_LIB: Option<&str> = option_env!("HANDTREE_LIBTORCH_LIB");

/// Opens `libtorch_cuda.so` once (from the linked libtorch's folder, else the loader's search
/// path) and keeps it loaded. Err holds the loader's reason, for the user's error message.
pub fn load_cuda_backend() -> Result<(), String> {
    static LOADED: OnceLock<Result<(), String>> = OnceLock::new();
    LOADED
        .get_or_init(|| {
            let mut reasons = Vec::new();
            let candidates = LIBTORCH_LIB
                .map(|dir| format!("{dir}/libtorch_cuda.so"))
                .into_iter()
                .chain(std::iter::once("libtorch_cuda.so".to_string()));
            for name in candidates {
                let c = CString::new(name.clone()).map_err(|e| e.to_string())?;
                // SAFETY: a NUL-terminated path; the handle is kept for the life of the process.
                let handle = unsafe { dlopen(c.as_ptr(), RTLD_NOW | RTLD_GLOBAL) };
                if !handle.is_null() {
                    return Ok(());
                }
                // SAFETY: dlerror returns null or a NUL-terminated message owned by the loader.
                let msg = unsafe {
                    let e = dlerror();
                    if e.is_null() {
                        "unknown error".to_string()
                    } else {
                        CStr::from_ptr(e).to_string_lossy().into_owned()
                    }
                };
                reasons.push(msg);
            }
            Err(reasons.join("; "))
        })
        .clone()
}

/// Whether libtorch sees a CUDA device (after loading its CUDA backend).
pub fn cuda_available() -> bool {
    load_cuda_backend().is_ok() && tch::Cuda::is_available()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cuda_backend_of_a_gpu_wheel_loads_without_a_gpu() {
        let Some(dir) = LIBTORCH_LIB else { return };
        if !std::path::Path::new(dir).join("libtorch_cuda.so").is_file() {
            // A CPU-only libtorch: nothing to load, and the error says why.
            assert!(load_cuda_backend().is_err());
            return;
        }
        load_cuda_backend().unwrap();
        // Registered: libtorch now answers from the CUDA runtime (no device on a CPU machine).
        let _ = tch::Cuda::device_count();
    }
}
