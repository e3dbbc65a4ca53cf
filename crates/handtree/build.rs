//! The binary finds libtorch by itself: an rpath to the folder the model crate linked against.
fn main() {
    if let Ok(dir) = std::env::var("DEP_HANDTREE_TORCH_LIB_DIR") {
        println!("cargo:rustc-link-arg-bins=-Wl,-rpath,{dir}");
        println!("cargo:rustc-link-arg-tests=-Wl,-rpath,{dir}");
    }
}
