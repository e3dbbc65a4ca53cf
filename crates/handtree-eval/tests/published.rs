//! The evaluator reproduces the published numbers of peer methods on NYU, from the files in
//! `data/nyu` (expected values: the papers' and the field's evaluation scripts).

use std::path::{Path, PathBuf};

use handtree_core::Dataset;
use handtree_eval::{JointSubset, Prediction, evaluate};

fn nyu() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/nyu")
}

fn pred(name: &str, file: &str) -> Prediction {
    Prediction { name: name.into(), path: nyu().join("results").join(file) }
}

#[test]
fn nyu_mean_errors_match_the_published_numbers() {
    let preds = [
        pred("DeepPrior++", "ICCVW17_NYU_DeepPrior++.txt"),
        pred("V2V-PoseNet", "CVPR18_NYU_V2V_PoseNet.txt"),
        pred("Pose-REN", "NEUCOM18_NYU_Pose_REN.txt"),
    ];
    let gt = nyu().join("nyu_test_groundtruth_label.txt");
    let eval = evaluate(Dataset::Nyu, &gt, &preds, JointSubset::All).unwrap();
    let expected = [12.238, 8.419, 11.811];
    for (m, want) in eval.methods.iter().zip(expected) {
        assert_eq!(m.frames, 8252);
        assert!((m.mean_error_mm - want).abs() < 0.0005, "{}: {} vs {want}", m.name, m.mean_error_mm);
    }
    // DeepPrior++'s max-error success rate at 20, 40, 80 mm: 44.7 %, 83.5 %, 98.0 %.
    let dpp = &eval.methods[0];
    for (t, want) in [(20.0, 44.7), (40.0, 83.5), (80.0, 98.0)] {
        let got = 100.0 * dpp.success_max_at(&eval.thresholds_mm, t).unwrap();
        assert!((got - want).abs() < 0.05, "SR@{t}: {got} vs {want}");
    }
    // Per-joint means average back to the overall mean (equal frame counts per joint).
    let avg: f64 = dpp.per_joint_mean_mm.iter().sum::<f64>() / 14.0;
    assert!((avg - dpp.mean_error_mm).abs() < 1e-9);
}

#[test]
fn paper_subset_scores_eleven_joints() {
    let gt = nyu().join("nyu_test_groundtruth_label.txt");
    let preds = [pred("DeepPrior++", "ICCVW17_NYU_DeepPrior++.txt")];
    let all = evaluate(Dataset::Nyu, &gt, &preds, JointSubset::All).unwrap();
    let sub = evaluate(Dataset::Nyu, &gt, &preds, JointSubset::Paper11).unwrap();
    assert_eq!(sub.joint_names.len(), 11);
    assert_eq!(sub.methods[0].per_joint_mean_mm[..], all.methods[0].per_joint_mean_mm[..11]);
    let err = evaluate(Dataset::Icvl, &gt, &preds, JointSubset::Paper11).unwrap_err();
    assert!(err.to_string().contains("only for nyu"));
}

#[test]
fn the_ground_truth_scores_zero() {
    let gt = nyu().join("nyu_test_groundtruth_label.txt");
    let eval =
        evaluate(Dataset::Nyu, &gt, &[Prediction { name: "gt".into(), path: gt.clone() }], JointSubset::All)
            .unwrap();
    assert_eq!(eval.methods[0].mean_error_mm, 0.0);
    assert!(eval.methods[0].success_max.iter().all(|&s| s == 1.0));
}

#[test]
fn icvl_results_are_scored_with_sixteen_joints() {
    let icvl = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/icvl");
    let preds = [Prediction { name: "V2V".into(), path: icvl.join("results/CVPR18_ICVL_V2V_PoseNet.txt") }];
    let eval =
        evaluate(Dataset::Icvl, &icvl.join("icvl_test_groundtruth_label.txt"), &preds, JointSubset::All)
            .unwrap();
    let m = &eval.methods[0];
    assert_eq!((m.frames, m.per_joint_mean_mm.len()), (1596, 16));
    // V2V-PoseNet reports 6.28 mm on ICVL; the field's scripts give 6.284.
    assert!((m.mean_error_mm - 6.284).abs() < 0.0005, "{}", m.mean_error_mm);
}
