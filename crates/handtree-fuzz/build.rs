//! The corpus replay test finds libtorch by itself: an rpath to the folder the model crate linked
//! against (the fuzz targets get theirs from scripts/fuzz.sh).
fn main() {
    if let Ok(dir) = std::env::var("DEP_HANDTREE_TORCH_LIB_DIR") {
        println!("cargo:rustc-link-arg-tests=-Wl,-rpath,{dir}");
    }
}
