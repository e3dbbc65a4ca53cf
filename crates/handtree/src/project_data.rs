//! Finding the evaluation data the project ships in `data/` (ground truth, published results,
//! centres files, one real NYU frame), used for defaults only: every default can also be given
//! explicitly on the command line.

use std::path::PathBuf;

/// The data folder: `$HANDTREE_DATA`, else `data/` in the current folder or one of its
/// ancestors (a checkout's root), else the `data/` of the source checkout this binary was built
/// from.
pub fn project_data_dir() -> Option<PathBuf> {
    if let Some(dir) = std::env::var_os("HANDTREE_DATA") {
        return Some(PathBuf::from(dir));
    }
    let marker = |p: &PathBuf| p.join("nyu").join("nyu_test_groundtruth_label.txt").is_file();
    let cwd = std::env::current_dir().ok()?;
    let from_cwd = cwd.ancestors().map(|a| a.join("data")).collect::<Vec<_>>();
    let from_source = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data");
    from_cwd.into_iter().chain([from_source]).find(marker)
}
