//! The data path on the one real NYU frame we have (`data/nyu/samples/depth_1_0000001.png`,
//! ground truth = line 1 of `nyu_test_groundtruth_label.txt`): centre estimate, cube crop, joints.

use std::path::{Path, PathBuf};

use handtree_core::{CentreParams, Crop, CropSpec, CropTransform, Dataset, estimate_centre};
use handtree_data::{CentreFormat, nyu, read_centres};

fn data() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/nyu")
}

/// Line 1 of the ground truth: 14 joints, uvd.
fn ground_truth_uvd() -> Vec<[f64; 3]> {
    let text = std::fs::read_to_string(data().join("nyu_test_groundtruth_label.txt")).unwrap();
    let v: Vec<f64> = text.lines().next().unwrap().split_whitespace().map(|t| t.parse().unwrap()).collect();
    v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[test]
fn estimated_centre_is_near_the_published_centres() {
    let cam = Dataset::Nyu.camera();
    let depth = nyu::read_depth(&data().join("samples/depth_1_0000001.png")).unwrap();
    let est = estimate_centre(&depth, &cam, &CentreParams::default()).unwrap();
    let ren = read_centres(&data().join("centers/ren_center_uvd.txt"), CentreFormat::Uvd, &cam).unwrap()[0]
        .unwrap();
    let v2v = read_centres(&data().join("centers/v2v_center_test_refined_xyz.txt"), CentreFormat::Xyz, &cam)
        .unwrap()[0]
        .unwrap();
    let (d_ren, d_v2v) = (dist(est, ren), dist(est, v2v));
    println!("estimated {est:?}: {d_ren:.1} mm from REN's centre, {d_v2v:.1} mm from V2V's");
    assert!(d_ren < 30.0 && d_v2v < 30.0, "{d_ren} {d_v2v}");
}

#[test]
fn crop_holds_every_joint_behind_the_surface() {
    let cam = Dataset::Nyu.camera();
    let depth = nyu::read_depth(&data().join("samples/depth_1_0000001.png")).unwrap();
    let centre = estimate_centre(&depth, &cam, &CentreParams::default()).unwrap();
    let t = CropTransform::new(cam, centre, CropSpec::default()).unwrap();
    let crop = Crop::new(&depth, t);
    for (j, uvd) in ground_truth_uvd().into_iter().enumerate() {
        let c = t.forward(cam.uvd_to_xyz(uvd));
        assert!(c[0] >= 0.0 && c[0] < 192.0 && c[1] >= 0.0 && c[1] < 192.0, "joint {j} outside: {c:?}");
        let p = crop.pixel_at(c[0], c[1]).unwrap();
        assert!(crop.hand_mask()[p], "joint {j} not over the hand");
        // Labels sit inside the finger: the surface is in front of them by less than 40 mm.
        let gap = c[2] - crop.depth()[p] as f64;
        println!("joint {j}: surface {gap:.1} mm in front");
        assert!((0.0..=40.0).contains(&gap), "joint {j}: gap {gap}");
    }
}
