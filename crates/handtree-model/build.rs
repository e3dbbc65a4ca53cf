//! Gives this crate's tests and every dependent binary an rpath to libtorch, so that nobody has
//! to set LD_LIBRARY_PATH. The folder comes from LIBTORCH (set by .cargo/config.toml to the
//! torch wheel installed by scripts/setup-torch.sh).
fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    let Ok(libtorch) = std::env::var("LIBTORCH") else {
        println!("cargo:warning=LIBTORCH is not set: run scripts/setup-torch.sh");
        return;
    };
    let lib = std::path::Path::new(&libtorch).join("lib");
    let lib = lib.canonicalize().unwrap_or(lib);
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
    println!("cargo:lib_dir={}", lib.display());
    // Where cuda.rs opens libtorch_cuda.so from when a run asks for a GPU.
    println!("cargo:rustc-env=HANDTREE_LIBTORCH_LIB={}", lib.display());
}
