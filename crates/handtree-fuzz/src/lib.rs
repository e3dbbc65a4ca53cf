//! One entry point per fuzz target: each feeds arbitrary bytes to one of handtree's parsers of
//! outside input, which must return `Ok` or an error, never panic, hang or allocate without
//! bound. `fuzz/` runs them under libFuzzer (`scripts/fuzz.sh`); the corpus replay test runs
//! every file of `fuzz/corpus/<target>/` through them on stable Rust, in CI.
#![deny(missing_docs)]

use std::path::Path;

use handtree_core::{CameraIntrinsics, DepthImage};
use handtree_data::{CentreFormat, DepthPng, NyuLabels, PngScratch, Sensor, decode_depth_png};

/// Every target, by name: the names of `fuzz/fuzz_targets/*.rs` and of the corpus folders.
pub const TARGETS: [&str; 12] = [
    "png_nyu",
    "png_gray16",
    "png_any",
    "msra_bin",
    "nyu_mat",
    "icvl_labels",
    "msra_joints",
    "hands2017_annotation",
    "result_file",
    "centres",
    "camera_toml",
    "run_config_toml",
];

/// The file name parsers see in their errors.
const NAME: &str = "fuzz-input";

/// Feeds `data` to target `target`'s parser. Panics only on an unknown target name.
pub fn run(target: &str, data: &[u8]) {
    let path = Path::new(NAME);
    let text = || std::str::from_utf8(data).ok();
    match target {
        "png_nyu" | "png_gray16" => {
            let kind = if target == "png_nyu" { DepthPng::NyuRgb8 } else { DepthPng::Gray16 };
            let mut out = DepthImage::zeros(0, 0);
            let _ = decode_depth_png(data, kind, path, &mut out, &mut PngScratch::default());
        }
        "png_any" => {
            if let Ok(kind) = DepthPng::of_png(data, path) {
                let mut out = DepthImage::zeros(0, 0);
                let _ = decode_depth_png(data, kind, path, &mut out, &mut PngScratch::default());
            }
        }
        "msra_bin" => {
            let _ = handtree_data::msra::parse_bin(data, path);
        }
        "nyu_mat" => {
            let _ = NyuLabels::parse(data, path);
        }
        "icvl_labels" => {
            if let Some(t) = text() {
                let _ = handtree_data::icvl::parse_labels(t, path);
            }
        }
        "msra_joints" => {
            if let Some(t) = text() {
                let _ = handtree_data::msra::parse_joints(t, path);
            }
        }
        "hands2017_annotation" => {
            if let Some(t) = text() {
                let _ = handtree_data::label_lines::parse::<21>(t, path);
                let _ = handtree_data::hands2017::parse_frame_list(t, path);
            }
        }
        "result_file" => {
            for joints in [14, 16, 21] {
                let _ = handtree_eval::PoseTable::parse_bytes(data, path, joints);
            }
        }
        "centres" => {
            if let Some(t) = text() {
                for format in [CentreFormat::Uvd, CentreFormat::Xyz] {
                    let _ = handtree_data::centres::parse_centres(t, path, format, &CameraIntrinsics::NYU);
                }
            }
        }
        "camera_toml" => {
            if let Some(t) = text() {
                let _ = Sensor::parse(t, path);
            }
        }
        "run_config_toml" => {
            if let Some(t) = text()
                && let Ok(c) = handtree_model::RunConfig::from_toml(t, NAME)
            {
                let _ = c.validate();
            }
        }
        other => panic!("unknown fuzz target {other:?} (known: {})", TARGETS.join(", ")),
    }
}
