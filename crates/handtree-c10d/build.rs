//! Compiles the C++ shim against the libtorch that torch-sys links (its folder arrives as
//! DEP_TCH_LIBTORCH_LIB), with torch-sys's own flags (C++17, the CXX11 ABI of the PyPI wheel).
//!
//! Gloo's headers (ProcessGroupGloo.hpp includes them; the wheel ships gloo's symbols in
//! libtorch_cpu but not its headers) come from HANDTREE_GLOO_INCLUDE, `.venv/gloo/include`
//! (scripts/setup-torch.sh unpacks Debian's libgloo-dev there) or /usr/include. Without them the
//! shim is built without Gloo and `ProcessGroup::init` says how to get it.
//!
//! Where the CUDA and NCCL headers of the nvidia-* wheels are present beside torch, a second
//! library, `libhandtree_nccl.so`, is built from cpp/nccl_backend.cpp; it links libtorch_cuda,
//! so it is opened only by a run on CUDA (HANDTREE_NCCL_LIBRARY names it).
use std::path::{Path, PathBuf};
use std::process::Command;

fn main() {
    println!("cargo:rerun-if-changed=cpp");
    println!("cargo:rerun-if-env-changed=HANDTREE_GLOO_INCLUDE");
    let manifest = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap());
    let out = PathBuf::from(std::env::var("OUT_DIR").unwrap());
    let lib =
        PathBuf::from(std::env::var("DEP_TCH_LIBTORCH_LIB").expect("torch-sys gives DEP_TCH_LIBTORCH_LIB"));
    let lib = lib.canonicalize().unwrap_or(lib);
    let include = lib.join("../include");
    let abi = torch_abi();
    let gloo = gloo_include(&manifest);

    let mut shim = base(&include, &abi);
    shim.file("cpp/c10d_shim.cpp");
    match &gloo {
        Some(dir) => {
            shim.include(dir).define("USE_C10D_GLOO", None);
        }
        None => {
            println!(
                "cargo:warning=gloo headers not found (run scripts/setup-torch.sh): \
                 handtree is built without CPU data parallelism"
            );
            shim.define("HANDTREE_NO_GLOO", None);
        }
    }
    shim.compile("handtree_c10d");
    println!("cargo:rustc-link-search=native={}", lib.display());
    println!("cargo:rustc-link-lib=dylib=torch_cpu");
    println!("cargo:rustc-link-lib=dylib=c10");
    // This crate's own tests find libtorch without LD_LIBRARY_PATH (dependents set their own).
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
    println!("cargo::rustc-check-cfg=cfg(handtree_gloo)");
    if gloo.is_some() {
        println!("cargo::rustc-cfg=handtree_gloo");
    }

    let nccl = nccl_library(&lib, &include, &abi, &out);
    println!(
        "cargo:rustc-env=HANDTREE_NCCL_LIBRARY={}",
        nccl.map(|p| p.display().to_string()).unwrap_or_default()
    );
}

/// Reruns this script when the folder `dir` changes, where it exists (a missing path named to
/// cargo would rerun the script on every build).
fn watch(dir: &Path) {
    if dir.exists() {
        println!("cargo:rerun-if-changed={}", dir.display());
    }
}

/// A C++ build with torch-sys's flags and libtorch's include folders.
fn base(include: &Path, abi: &str) -> cc::Build {
    let mut b = cc::Build::new();
    b.cpp(true)
        .std("c++17")
        .include(include)
        .include(include.join("torch/csrc/api/include"))
        .define("_GLIBCXX_USE_CXX11_ABI", abi)
        .flag_if_supported("-Wno-c++20-extensions")
        .flag_if_supported("-Wno-unused-parameter")
        .warnings(false);
    b
}

/// The CXX11 ABI the wheel was built with: torch-sys's LIBTORCH_CXX11_ABI, else 1 (every
/// PyPI wheel since torch 2.7).
fn torch_abi() -> String {
    println!("cargo:rerun-if-env-changed=LIBTORCH_CXX11_ABI");
    std::env::var("LIBTORCH_CXX11_ABI").unwrap_or_else(|_| "1".to_string())
}

fn gloo_include(manifest: &Path) -> Option<PathBuf> {
    // setup-torch.sh always makes .venv/gloo (empty where the download failed).
    watch(&manifest.join("../../.venv/gloo"));
    watch(Path::new("/usr/include/gloo"));
    let candidates = std::env::var_os("HANDTREE_GLOO_INCLUDE")
        .map(PathBuf::from)
        .into_iter()
        .chain([manifest.join("../../.venv/gloo/include"), PathBuf::from("/usr/include")]);
    for dir in candidates {
        let header = dir.join("gloo/context.h");
        if header.is_file() {
            return Some(dir.canonicalize().unwrap_or(dir));
        }
    }
    None
}

/// Builds `libhandtree_nccl.so` where the CUDA runtime, CRT, CCCL and NCCL headers of the
/// nvidia wheels sit beside torch; returns its path.
fn nccl_library(lib: &Path, include: &Path, abi: &str, out: &Path) -> Option<PathBuf> {
    let nvidia = lib.join("../../nvidia");
    let cuda = nvidia.join("cu13/include");
    let nccl = nvidia.join("nccl/include");
    let needed = [
        cuda.join("cuda_runtime_api.h"),
        cuda.join("crt/host_config.h"),
        cuda.join("cccl/cuda/std/cstdint"),
        nccl.join("nccl.h"),
    ];
    if !lib.join("libtorch_cuda.so").is_file() {
        return None;
    }
    watch(&cuda);
    watch(&nccl);
    if let Some(missing) = needed.iter().find(|h| !h.exists()) {
        println!(
            "cargo:warning=no NCCL data parallelism: {} is missing (scripts/setup-torch.sh installs the CUDA header wheels)",
            missing.display()
        );
        return None;
    }
    let target = out.join("libhandtree_nccl.so");
    let compiler = base(include, abi).get_compiler();
    let status = Command::new(compiler.path())
        .args(["-std=c++17", "-O2", "-shared", "-fPIC", "-w"])
        .arg(format!("-D_GLIBCXX_USE_CXX11_ABI={abi}"))
        .args(["-DUSE_C10D_NCCL", "-DUSE_CUDA"])
        .arg(format!("-I{}", include.display()))
        .arg(format!("-I{}", include.join("torch/csrc/api/include").display()))
        .arg(format!("-I{}", cuda.display()))
        .arg(format!("-I{}", cuda.join("cccl").display()))
        .arg(format!("-I{}", nccl.display()))
        .arg("cpp/nccl_backend.cpp")
        .arg(format!("-L{}", lib.display()))
        .args(["-Wl,--no-as-needed", "-ltorch_cuda", "-ltorch_cpu", "-lc10_cuda", "-lc10"])
        .arg(format!("-Wl,-rpath,{}", lib.display()))
        .arg("-o")
        .arg(&target)
        .status();
    match status {
        Ok(s) if s.success() => Some(target),
        other => {
            println!("cargo:warning=libhandtree_nccl.so did not build ({other:?}): no NCCL data parallelism");
            None
        }
    }
}
