//! Synthetic hands written in the public datasets' exact folder layouts, file formats, joint
//! layouts and cameras (see `dataset_root`), so that every reader, `handtree train --dataset`,
//! `handtree test` and `handtree crossval` run on them as on the real data.
//!
//! Joints a dataset labels that the canonical hand lacks are placed on the hand model where
//! the dataset defines them: NYU's second point per knuckle (`*_a`) midway along the bone
//! towards the next joint; NYU's palm points from the hand frame (wrist sides 22 mm either side
//! of the wrist, the palm centre midway between the wrist and the middle MCP, the palm's index
//! and little-finger points midway between the wrist and those MCPs); ICVL's palm point at the
//! palm centre.

use std::path::Path;

use handtree_core::{CameraIntrinsics, Dataset, HandFrame, JointLayout, Joints};
use nalgebra::Vector3;

use super::writer::EncodeFrame;
use super::{SynthConfig, SynthSample, TEST_STREAM_SALT};
use crate::error::DataError;
use crate::hands2017;
use crate::icvl::{self, IcvlLabel};
use crate::msra::{self, GESTURES, SUBJECTS};
use crate::nyu::{self, NyuLabels};

/// The labels of a canonical hand (camera mm) in `layout`.
pub fn labels_in(layout: JointLayout, hand: &Joints) -> Vec<[f64; 3]> {
    let mut out = Vec::new();
    labels_into(layout, hand, &mut out);
    out
}

/// [`labels_in`] into `out` (cleared first; no allocation once it has the capacity): the
/// synthetic stream's labels in a run's layout.
pub fn labels_into(layout: JointLayout, hand: &Joints, out: &mut Vec<[f64; 3]>) {
    let h = layout.hand();
    out.clear();
    if layout == JointLayout::Canonical21 {
        out.extend_from_slice(hand);
        return;
    }
    out.resize(h.len(), [f64::NAN; 3]);
    for (c, j) in h.canonical.iter().enumerate() {
        if let Some(j) = j {
            out[*j] = hand[c];
        }
    }
    let frame = HandFrame::of(hand);
    let p = |v: [f64; 3]| Vector3::from(v);
    let mid = |a: [f64; 3], b: [f64; 3]| {
        let m = (p(a) + p(b)) / 2.0;
        [m.x, m.y, m.z]
    };
    let at = |x: f64, y: f64| {
        let q = frame.to_camera(Vector3::new(x, y, 0.0));
        [q.x, q.y, q.z]
    };
    let (wrist, index, middle, pinky) = (hand[0], hand[5], hand[9], hand[17]);
    for (j, name) in h.names.iter().enumerate() {
        if out[j][0].is_finite() {
            continue;
        }
        out[j] = match *name {
            "wrist_ulnar" => at(-22.0, 0.0),
            "wrist_radial" => at(22.0, 0.0),
            "palm" => mid(wrist, middle),
            "palm_index" => mid(wrist, index),
            "palm_pinky" => mid(wrist, pinky),
            _ => {
                // A second knuckle point: midway to the next joint towards the tip.
                let f = h.finger_of(j).expect("only finger joints remain");
                let chain = h.fingers[f as usize];
                let k = chain.iter().position(|&c| c == j).expect("on its finger");
                mid(out[chain[k - 1]], out[chain[k + 1]])
            }
        };
    }
}

/// The synthetic distribution seen through `dataset`'s camera and image size (ICVL and MSRA
/// sensors are closer to the hand: 250-450 mm; HANDS2017's 300-600 mm).
pub fn config_for(dataset: Dataset, base: &SynthConfig) -> SynthConfig {
    let (width, height) = dataset.image_size();
    let mut c = SynthConfig { width, height, camera: dataset.camera(), ..base.clone() };
    match dataset {
        Dataset::Icvl | Dataset::Msra => c.distance_mm = [250.0, 450.0],
        // BigHand's frames: the hand at arm's length from a head- or table-mounted SR300.
        Dataset::Hands2017 => c.distance_mm = [300.0, 600.0],
        Dataset::Nyu | Dataset::Synth => {}
    }
    c
}

/// Renders `count` frames of stream `seed` in parallel; `encode` gives frame `i`'s file.
fn render(
    config: &SynthConfig,
    seed: u64,
    count: usize,
    encode: &EncodeFrame,
) -> Result<Vec<SynthSample>, DataError> {
    super::writer::render_frames(config, seed, count, &|_| {}, encode)
}

/// The seed of NYU kinect `k`'s frames (each kinect renders hands of its own).
fn kinect_seed(seed: u64, k: usize) -> u64 {
    seed ^ (k as u64).wrapping_mul(0x4B1_7EC7_0000_0001)
}

/// The field's ground-truth file: one line per frame, `u v d` per joint of `layout`.
fn write_ground_truth(path: &Path, frames: &[Vec<[f64; 3]>]) -> Result<(), DataError> {
    use std::fmt::Write as _;
    let mut text = String::new();
    for f in frames {
        for (j, p) in f.iter().enumerate() {
            let _ = write!(text, "{}{} {} {}", if j == 0 { "" } else { " " }, p[0], p[1], p[2]);
        }
        text.push('\n');
    }
    handtree_core::write_atomic(path, text.as_bytes()).map_err(|e| DataError::io(path, e))
}

/// NYU: `root/train` (`count` frames per kinect) and `root/test` (`test` frames), each with
/// three kinects' `depth_<k>_<n>.png` and a `joint_data.mat` of the 36 NYU joints; and, as the
/// field distributes it, `root/nyu_test_groundtruth_label.txt` (kinect 1's test frames, the 14
/// evaluated joints in uvd).
pub fn write_nyu(
    root: &Path,
    base: &SynthConfig,
    seed: u64,
    count: usize,
    test: usize,
) -> Result<(), DataError> {
    let config = config_for(Dataset::Nyu, base);
    for (name, seed, n) in [("train", seed, count), ("test", seed ^ TEST_STREAM_SALT, test)] {
        if n == 0 {
            continue;
        }
        let dir = root.join(name);
        std::fs::create_dir_all(&dir).map_err(|e| DataError::io(&dir, e))?;
        let (mut uvd, mut xyz, mut evaluated) = (Vec::new(), Vec::new(), Vec::new());
        for k in 0..3 {
            let samples = render(&config, kinect_seed(seed, k), n, &|i, s| {
                let path = dir.join(nyu::depth_file_name(k, i));
                Ok((nyu::depth_bytes(&path, s)?, path))
            })?;
            for s in &samples {
                let labels = labels_in(JointLayout::Nyu36, &s.joints);
                let frame_uvd: Vec<[f64; 3]> = labels.iter().map(|&p| config.camera.xyz_to_uvd(p)).collect();
                if k == 0 {
                    evaluated
                        .push(handtree_core::joint_layout::NYU14_OF_NYU36.map(|j| frame_uvd[j]).to_vec());
                }
                uvd.extend(frame_uvd);
                xyz.extend(labels);
            }
        }
        NyuLabels::new(3, n, 36, uvd, xyz).write(&dir.join("joint_data.mat"), true)?;
        if name == "test" {
            write_ground_truth(&root.join("nyu_test_groundtruth_label.txt"), &evaluated)?;
        }
    }
    Ok(())
}

/// ICVL: `root/Training/labels.txt` with `Depth/synth/image_<n>.png` (`count` frames), and
/// `root/Testing/test_seq_{1,2}.txt` with `Depth/test_seq_{1,2}/image_<n>.png` (`test` frames,
/// half in each), 16 ICVL joints in uvd; and `root/icvl_test_groundtruth_label.txt`, the test
/// labels in the field's ground-truth format.
pub fn write_icvl(
    root: &Path,
    base: &SynthConfig,
    seed: u64,
    count: usize,
    test: usize,
) -> Result<(), DataError> {
    let config = config_for(Dataset::Icvl, base);
    let first = test.div_ceil(2);
    let mut evaluated = Vec::new();
    let sets = [
        ("Training", "labels.txt", "synth", seed, count),
        ("Testing", "test_seq_1.txt", "test_seq_1", seed ^ TEST_STREAM_SALT, first),
        ("Testing", "test_seq_2.txt", "test_seq_2", seed ^ TEST_STREAM_SALT ^ 2, test - first),
    ];
    for (split, file, seq, seed, n) in sets {
        if n == 0 && split == "Training" {
            continue;
        }
        let depth_dir = root.join(split).join("Depth").join(seq);
        std::fs::create_dir_all(&depth_dir).map_err(|e| DataError::io(&depth_dir, e))?;
        let image = |i: usize| format!("{seq}/image_{i:04}.png");
        let samples = render(&config, seed, n, &|i, s| {
            let path = root.join(split).join("Depth").join(image(i));
            Ok((icvl::depth_bytes(&path, s)?, path))
        })?;
        let labels: Vec<IcvlLabel> = samples
            .iter()
            .enumerate()
            .map(|(i, s)| IcvlLabel {
                image: image(i),
                uvd: uvd_array(&labels_in(JointLayout::Icvl16, &s.joints), &config.camera),
            })
            .collect();
        icvl::write_labels(&root.join(split).join(file), &labels)?;
        if split == "Testing" {
            evaluated.extend(labels.iter().map(|l| l.uvd.to_vec()));
        }
    }
    write_ground_truth(&root.join("icvl_test_groundtruth_label.txt"), &evaluated)
}

fn uvd_array<const N: usize>(xyz: &[[f64; 3]], camera: &CameraIntrinsics) -> [[f64; 3]; N] {
    std::array::from_fn(|j| camera.xyz_to_uvd(xyz[j]))
}

/// MSRA 2015: `root/P0 .. P<subjects-1>`, each with `count / subjects` frames spread over its
/// first three gesture folders (`NNNNNN_depth.bin` + `joint.txt`, 21 MSRA joints). Each
/// subject's frames come from a stream of its own.
pub fn write_msra(
    root: &Path,
    base: &SynthConfig,
    seed: u64,
    subjects: usize,
    count: usize,
) -> Result<(), DataError> {
    if subjects == 0 || subjects > SUBJECTS {
        return Err(DataError::format(
            root,
            format!("--subjects {subjects}: MSRA has 1 to {SUBJECTS} subjects"),
        ));
    }
    let per_subject = count / subjects;
    if per_subject == 0 {
        return Err(DataError::format(root, format!("{count} frames cannot fill {subjects} subjects")));
    }
    let config = config_for(Dataset::Msra, base);
    let gestures = 3.min(per_subject);
    for s in 0..subjects {
        for (g, gesture) in GESTURES.iter().take(gestures).enumerate() {
            let n = per_subject / gestures + usize::from(g < per_subject % gestures);
            let dir = root.join(format!("P{s}")).join(gesture);
            std::fs::create_dir_all(&dir).map_err(|e| DataError::io(&dir, e))?;
            let stream = seed ^ ((s * 64 + g) as u64).wrapping_mul(0x35A_0000_0000_0001);
            let samples = render(&config, stream, n, &|i, depth| {
                Ok((msra::bin_bytes(depth), dir.join(msra::bin_file_name(i))))
            })?;
            let joints: Vec<[[f64; 3]; 21]> = samples
                .iter()
                .map(|x| {
                    let l = labels_in(JointLayout::Msra21, &x.joints);
                    std::array::from_fn(|j| l[j])
                })
                .collect();
            msra::write_joints(&dir.join("joint.txt"), &joints)?;
        }
    }
    Ok(())
}

/// HANDS2017 (see `hands2017`): `root/training/` with `count` frames (`images/image_D*.png`,
/// `Training_Annotation.txt`, 21 joints xyz mm), and `root/frame/` with `test` frames
/// (`images/`, `BoundingBox.txt`) and their labels in `Test_Annotation.txt`; and
/// `root/hands2017_test_groundtruth_label.txt`, the test labels in the field's uvd format.
pub fn write_hands2017(
    root: &Path,
    base: &SynthConfig,
    seed: u64,
    count: usize,
    test: usize,
) -> Result<(), DataError> {
    let config = config_for(Dataset::Hands2017, base);
    let sets = [
        ("training", hands2017::TRAINING_ANNOTATION, seed, count),
        ("frame", hands2017::TEST_ANNOTATION, seed ^ TEST_STREAM_SALT, test),
    ];
    for (split, annotation, seed, n) in sets {
        if n == 0 {
            continue;
        }
        let images = root.join(split).join("images");
        std::fs::create_dir_all(&images).map_err(|e| DataError::io(&images, e))?;
        let samples = render(&config, seed, n, &|i, s| {
            let path = images.join(hands2017::image_name(i));
            Ok((hands2017::depth_bytes(&path, s)?, path))
        })?;
        let labels: Vec<_> = samples
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let l = labels_in(JointLayout::Hands21, &s.joints);
                (hands2017::image_name(i), std::array::from_fn(|j| l[j]))
            })
            .collect();
        hands2017::write_annotation(&root.join(annotation), &labels)?;
        if split == "frame" {
            let uvd: Vec<Vec<[f64; 3]>> = labels
                .iter()
                .map(|(_, xyz)| xyz.iter().map(|&p| config.camera.xyz_to_uvd(p)).collect())
                .collect();
            // Each frame's hand box in pixels (left, top, right, bottom), 20 px of margin.
            let boxes: Vec<(String, [f64; 4])> = labels
                .iter()
                .zip(&uvd)
                .map(|((name, _), f)| {
                    let [l, t, r, b] = f.iter().fold(
                        [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY],
                        |[l, t, r, b], p| [l.min(p[0]), t.min(p[1]), r.max(p[0]), b.max(p[1])],
                    );
                    (name.clone(), [l - 20.0, t - 20.0, r + 20.0, b + 20.0])
                })
                .collect();
            hands2017::write_frame_list(&root.join(hands2017::TEST_FRAMES), &boxes)?;
            write_ground_truth(&root.join("hands2017_test_groundtruth_label.txt"), &uvd)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::Synthesizer;

    #[test]
    fn every_layout_is_labelled_on_the_hand() {
        let mut s = Synthesizer::new(SynthConfig::default());
        let hand = s.generate(3, 0).joints;
        for layout in JointLayout::ALL {
            let l = labels_in(layout, &hand);
            assert_eq!(l.len(), layout.len());
            assert!(l.iter().flatten().all(|v| v.is_finite()), "{layout}");
            // Every joint within a hand's reach of the palm centre.
            let c = layout.hand().palm_centre(&l);
            for (j, p) in l.iter().enumerate() {
                let d = ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt();
                assert!(d < 200.0, "{layout} joint {j}: {d} mm from the palm");
            }
        }
        // NYU's 14 of its 36 are the evaluated joints.
        let nyu36 = labels_in(JointLayout::Nyu36, &hand);
        let nyu14 = labels_in(JointLayout::Nyu14, &hand);
        let pick = JointLayout::Nyu14.selection_from(JointLayout::Nyu36).unwrap();
        for (a, &b) in nyu14.iter().zip(&pick) {
            assert_eq!(*a, nyu36[b]);
        }
    }
}
