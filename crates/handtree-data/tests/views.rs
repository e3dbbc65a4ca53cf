//! Dataset views over folders the tests write in each format: labels in memory, frames read on
//! demand (in parallel), MSRA's directory walk and leave-one-subject-out split.

use handtree_core::DepthImage;
use handtree_data::icvl::{self, IcvlLabel};
use handtree_data::{FrameSource, IcvlSet, MsraSet, NyuDir, NyuLabels, msra, nyu};

fn image(seed: usize) -> DepthImage {
    DepthImage::from_mm(32, 24, (0..32 * 24).map(|i| ((i * 7 + seed * 13) % 600 + 300) as f32).collect())
}

#[test]
fn nyu_folder_reads_frames_on_demand() {
    let dir = tempfile::tempdir().unwrap();
    let (k, n, j) = (2, 3, 36);
    let xyz: Vec<[f64; 3]> = (0..k * n * j).map(|i| [i as f64, -(i as f64), 500.0 + i as f64]).collect();
    NyuLabels::new(k, n, j, xyz.clone(), xyz.clone())
        .write(&dir.path().join("joint_data.mat"), true)
        .unwrap();
    for f in 0..n {
        nyu::write_depth(&dir.path().join(nyu::depth_file_name(1, f)), &image(f)).unwrap();
    }
    let set = NyuDir::open(dir.path(), 1).unwrap();
    assert_eq!(set.len(), 3);
    assert_eq!(set.layout(), handtree_core::JointLayout::Nyu36);
    assert!(set.depth_path(2).ends_with("depth_2_0000003.png"));
    let frames = set.load_many(&[2, 0, 1]);
    for (f, frame) in [2, 0, 1].into_iter().zip(frames) {
        let frame = frame.unwrap();
        assert_eq!(frame.depth, image(f));
        assert_eq!(frame.joints, xyz[(n + f) * j..(n + f + 1) * j].to_vec());
    }
    // A missing frame is an error naming it, not a panic.
    std::fs::remove_file(set.depth_path(1)).unwrap();
    assert!(set.load(1).unwrap_err().to_string().contains("depth_2_0000002.png"));
    assert!(NyuDir::open(dir.path(), 5).is_err());
}

#[test]
fn icvl_set_converts_uvd_labels() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("Depth/seq")).unwrap();
    let mut uvd = [[0.0; 3]; 16];
    uvd[0] = [160.0, 120.0, 400.0];
    let labels = vec![IcvlLabel { image: "seq/image_0000.png".into(), uvd }];
    icvl::write_labels(&dir.path().join("test.txt"), &labels).unwrap();
    icvl::write_depth(&dir.path().join("Depth/seq/image_0000.png"), &image(1)).unwrap();
    let set = IcvlSet::open(&dir.path().join("test.txt"), &dir.path().join("Depth")).unwrap();
    let frame = set.load(0).unwrap();
    assert_eq!(frame.joints[0], [0.0, 0.0, 400.0]);
    assert_eq!(frame.depth, image(1));
}

#[test]
fn msra_walk_and_leave_one_subject_out() {
    let dir = tempfile::tempdir().unwrap();
    for (subject, gesture, frames) in [(0, "1", 2), (0, "TIP", 1), (3, "Y", 2), (8, "5", 1)] {
        let g = dir.path().join(format!("P{subject}")).join(gesture);
        std::fs::create_dir_all(&g).unwrap();
        let joints: Vec<[[f64; 3]; 21]> =
            (0..frames).map(|f| [[subject as f64, f as f64, 300.0]; 21]).collect();
        msra::write_joints(&g.join("joint.txt"), &joints).unwrap();
        for f in 0..frames {
            msra::write_bin(&g.join(msra::bin_file_name(f)), &image(f)).unwrap();
        }
    }
    let set = MsraSet::open(dir.path()).unwrap();
    assert_eq!(set.len(), 6);
    // Field order: subjects, then gestures in MSRA's folder order ("1" before "TIP").
    let order: Vec<(usize, &str, usize)> =
        set.frames.iter().map(|f| (f.subject, f.gesture, f.index)).collect();
    assert_eq!(order, vec![(0, "1", 0), (0, "1", 1), (0, "TIP", 0), (3, "Y", 0), (3, "Y", 1), (8, "5", 0)]);
    assert_eq!(set.load(4).unwrap().depth, image(1));
    let (train, test) = set.fold(3);
    assert_eq!((train.len(), test.len()), (4, 2));
    assert!(test.frames.iter().all(|f| f.subject == 3) && train.frames.iter().all(|f| f.subject != 3));
    assert!(MsraSet::open(&dir.path().join("P0")).is_err());
}
