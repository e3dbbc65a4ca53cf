//! Finding the project's shared data (`../shared/data` beside the checkout), used for defaults
//! only: every default can also be given explicitly on the command line.

use std::path::PathBuf;

/// The shared data folder: `$HANDTREE_SHARED_DATA`, else `shared/data` in the current folder or
/// one of its parents' siblings (`../shared/data`, ...), else beside the source checkout.
pub fn shared_data_dir() -> Option<PathBuf> {
    if let Some(dir) = std::env::var_os("HANDTREE_SHARED_DATA") {
        return Some(PathBuf::from(dir));
    }
    let cwd = std::env::current_dir().ok()?;
    let from_cwd = cwd.ancestors().map(|a| a.join("shared").join("data"));
    let from_source = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .ancestors()
        .map(|a| a.join("shared").join("data"))
        .collect::<Vec<_>>();
    from_cwd.chain(from_source).find(|p| p.is_dir())
}
