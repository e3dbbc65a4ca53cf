//! Pose assembly and the loss's objective, on every joint layout: the local poses and the
//! global pose have the layout's joints, the palm viewpoint uses its palm joints, L_dyn acts
//! only where the layout has four-joint fingers, the objective is finite and back-propagates,
//! method 7 replaces exactly the palm joints (by the template rotated by the quaternion, at the
//! predicted palm's centroid), local poses are averaged joint by joint, the quaternion's matrix
//! is the rotation's, and `loss()` assembles the paper's weights on the (c/2)^2 scale.

use handtree_core::{Crop, CropSpec, CropTransform, Finger, JointLayout, PalmTemplate};
use handtree_data::synth::layouts::labels_in;
use handtree_data::{SynthConfig, Synthesizer};
use handtree_model::batch::{BatchData, BatchTensors, SampleScratch, write_sample};
use handtree_model::config::{Preset, RunConfig, Variant, ViewpointPalm};
use handtree_model::loss::{appearance, assemble_local, final_pose, loss, quaternion_matrix};
use handtree_model::network::{Outputs, PARTS, TreeNet};
use nalgebra::{Quaternion, UnitQuaternion};
use tch::{Device, Kind, Tensor, nn};

/// Three synthetic hands labelled in `layout`, as a batch of `c`'s crops, with their palm
/// template; `kind` of the tensors.
fn batch_of(layout: JointLayout, c: &RunConfig, kind: Kind) -> (BatchTensors, PalmTemplate) {
    let hand = layout.hand();
    let mut synth = Synthesizer::new(SynthConfig::default());
    let samples: Vec<_> = (0..3).map(|i| (synth.generate(8, i), synth.depth().clone())).collect();
    let spec = CropSpec { cube_mm: c.model.cube_mm, size: c.model.input_size };
    let labels: Vec<Vec<[f64; 3]>> = samples.iter().map(|(s, _)| labels_in(layout, &s.joints)).collect();
    let viewpoint = c.model.viewpoint_joints();
    let palms: Vec<Vec<[f64; 3]>> =
        labels.iter().map(|l| viewpoint.iter().map(|&j| l[j]).collect()).collect();
    let template = PalmTemplate::mean_of(&palms);
    let mut batch = BatchData::new(samples.len(), spec.size, spec.cube_mm, hand.len());
    for (b, ((_, depth), l)) in samples.iter().zip(&labels).enumerate() {
        let t = CropTransform::new(SynthConfig::default().camera, hand.palm_centre(l), spec).unwrap();
        let crop = Crop::new(depth, t);
        let dynamics = &c.loss.dynamics_params;
        let scratch = &mut SampleScratch::default();
        write_sample(&mut batch, b, &crop, hand, l, dynamics, (&template, &viewpoint), scratch);
    }
    (BatchTensors::new(&batch, Device::Cpu, kind), template)
}

/// The config of method 7 on the tiny preset, predicting `layout`.
fn config(layout: JointLayout) -> RunConfig {
    let mut c = RunConfig::preset(Preset::Tiny).with_variant(Variant::M7Palm).unwrap();
    c.model.joints = layout;
    c.validate().unwrap();
    c
}

#[test]
fn every_layout_trains_through_the_network_and_the_loss() {
    let layouts = JointLayout::ALL
        .into_iter()
        .flat_map(|l| [(l, ViewpointPalm::All), (l, ViewpointPalm::WithoutThumb)]);
    for (layout, viewpoint_palm) in layouts {
        let hand = layout.hand();
        let mut c = config(layout);
        c.model.viewpoint_palm = viewpoint_palm;
        if c.validate().is_err() {
            // Too few palm joints besides the thumb's (NYU 14): refused by the configuration.
            assert!(hand.palm.iter().filter(|&&j| hand.finger_of(j) != Some(Finger::Thumb)).count() < 3);
            continue;
        }
        let viewpoint = c.model.viewpoint_joints();
        let what = format!("{layout} {viewpoint_palm:?}");
        let (bt, template) = batch_of(layout, &c, Kind::Float);
        let vs = nn::VarStore::new(Device::Cpu);
        let net = TreeNet::new(&vs.root(), &c.model).unwrap();
        let out = net.forward(&bt.input, true);
        let n = bt.input.size()[0];
        assert_eq!(out.global.as_ref().unwrap().size(), [n, 3 * hand.len() as i64], "{what}");
        for (slot, local) in out.local.iter().enumerate() {
            if let Some(l) = local {
                let joints = PARTS[slot].local_joints(hand, c.model.local_palm).len() as i64;
                assert_eq!(l.size(), [n, 3 * joints], "{what} {}", PARTS[slot].name());
            }
        }
        let l = loss(&out, &bt, &c.model, &c.loss);
        let v = l.values();
        assert!(v.total.is_finite() && v.total > 0.0, "{what}: {v:?}");
        // L_dyn's targets are "free" where the layout has no four-joint fingers: no loss.
        if hand.dynamics.is_none() {
            assert_eq!(v.dynamics, 0.0, "{what}");
        }
        out.backward(&l.objective);
        let grads: f64 =
            vs.trainable_variables().iter().map(|t| t.grad().abs().sum(Kind::Double).double_value(&[])).sum();
        assert!(grads.is_finite() && grads > 0.0, "{what}");
        // Method 7: only the viewpoint's joints come from it (every palm joint, or all but the
        // thumb's).
        let half = c.model.cube_mm / 2.0;
        let flat: Vec<f64> = template.points.iter().flat_map(|p| p.map(|x| x / half)).collect();
        let t = Tensor::from_slice(&flat).view([-1, 3]).to_kind(Kind::Float);
        let with_palm = final_pose(&out, &c.model, &t);
        let mut without = c.model.clone();
        without.palm_from_viewpoint = false;
        let plain = final_pose(&out, &without, &t);
        let changed = (with_palm - plain).abs().sum_dim_intlist([0i64, 2].as_slice(), false, Kind::Float);
        let moved = |j: usize| changed.double_value(&[j as i64]) > 0.0;
        for j in 0..hand.len() {
            assert!(!moved(j) || viewpoint.contains(&j), "{what}: joint {j} changed");
        }
        assert!(viewpoint.iter().all(|&j| moved(j)), "{what}: the palm comes from the viewpoint");
        if viewpoint_palm == ViewpointPalm::WithoutThumb {
            if layout == JointLayout::Canonical21 {
                assert_eq!(viewpoint, [0, 5, 17], "wrist, index and pinky MCP: the thumb CMC is out");
            }
            assert!(viewpoint.iter().all(|&j| hand.finger_of(j) != Some(Finger::Thumb)), "{what}");
        }
    }
}

fn values(t: &Tensor) -> Vec<f64> {
    Vec::try_from(t.to_kind(Kind::Double).flatten(0, -1)).unwrap()
}

#[test]
fn the_quaternion_matrix_is_the_rotation_of_the_quaternion() {
    let mut rng = handtree_core::Rng::new(3);
    for _ in 0..20 {
        let q: [f64; 4] = std::array::from_fn(|_| rng.uniform(-1.0, 1.0));
        let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
        let q = q.map(|x| x / n);
        let m = values(&quaternion_matrix(&Tensor::from_slice(&q).view([1, 4])));
        let r = UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3])).to_rotation_matrix();
        for i in 0..3 {
            for j in 0..3 {
                assert!((m[3 * i + j] - r[(i, j)]).abs() < 1e-12, "{q:?} ({i}, {j})");
            }
        }
    }
}

/// Each joint of the assembled local pose is the mean of every local-pose output of it: a
/// finger root that is also a palm joint (the canonical thumb CMC, index and pinky MCPs) counts
/// twice in its finger's pose.
#[test]
fn local_poses_are_averaged_joint_by_joint() {
    let c = RunConfig::preset(Preset::Tiny).with_variant(Variant::M2Palm).unwrap();
    let hand = c.model.joints.hand();
    let local: Vec<Option<Tensor>> = PARTS
        .iter()
        .enumerate()
        .map(|(slot, part)| {
            let joints = part.local_joints(hand, c.model.local_palm);
            let v: Vec<f64> = joints.iter().flat_map(|&j| [j as f64, slot as f64, 1.0]).collect();
            Some(Tensor::from_slice(&v).view([1, -1]))
        })
        .collect();
    let out = Outputs { local, quaternion: None, global: None, first_block: None };
    let pose = values(&assemble_local(&out, &c.model).unwrap());
    for j in 0..hand.len() {
        let outputs: Vec<usize> = (0..PARTS.len())
            .flat_map(|s| {
                PARTS[s].local_joints(hand, true).into_iter().filter(move |&k| k == j).map(move |_| s)
            })
            .collect();
        let mean_slot = outputs.iter().sum::<usize>() as f64 / outputs.len() as f64;
        assert_eq!(pose[3 * j], j as f64, "joint {j}: its own position");
        assert!((pose[3 * j + 1] - mean_slot).abs() < 1e-12, "joint {j}: the mean of {outputs:?}");
    }
    // The wrist is in the five finger poses and the palm's; the thumb CMC twice in the thumb's.
    assert_eq!((0..PARTS.len()).filter(|&s| PARTS[s].local_joints(hand, true).contains(&0)).count(), 6);
    assert!((pose[3 + 1] - (0.0 + 0.0 + 1.0 + 2.0 + 3.0 + 4.0 + 5.0) / 7.0).abs() < 1e-12);
}

/// Method 7's palm joints: the template rotated by the quaternion, at the centroid of the
/// fused pose's palm joints; with the identity and the template's own shape, the pose is kept.
#[test]
fn the_palm_from_the_viewpoint_is_the_rotated_template_at_the_palm_centroid() {
    let c = config(JointLayout::Canonical21);
    let hand = c.model.joints.hand();
    let template =
        Tensor::from_slice(&[0.0, 0.0, 0.0, 0.1, 0.1, 0.0, 0.1, 0.3, 0.0, -0.1, 0.3, 0.0]).view([4, 3]);
    let global: Vec<f64> = (0..hand.len() * 3).map(|i| (i as f64 * 0.37).sin() * 0.5).collect();
    let g = Tensor::from_slice(&global).view([1, -1]);
    let angle = 0.7f64;
    let q = [(angle / 2.0).cos(), 0.0, 0.0, (angle / 2.0).sin()];
    let out = Outputs {
        local: vec![],
        quaternion: Some(Tensor::from_slice(&q).view([1, 4])),
        global: Some(g),
        first_block: None,
    };
    let pose = values(&final_pose(&out, &c.model, &template));
    let centroid: Vec<f64> =
        (0..3).map(|k| hand.palm.iter().map(|&j| global[3 * j + k]).sum::<f64>() / 4.0).collect();
    let t = values(&template);
    let (cos, sin) = (angle.cos(), angle.sin());
    for (p, &j) in hand.palm.iter().enumerate() {
        let (x, y, z) = (t[3 * p], t[3 * p + 1], t[3 * p + 2]);
        let want = [cos * x - sin * y + centroid[0], sin * x + cos * y + centroid[1], z + centroid[2]];
        for k in 0..3 {
            assert!((pose[3 * j + k] - want[k]).abs() < 1e-9, "palm joint {j} axis {k}");
        }
    }
    for j in (0..hand.len()).filter(|j| !hand.palm.contains(j)) {
        assert_eq!(pose[3 * j..3 * j + 3], global[3 * j..3 * j + 3], "joint {j} is the fused pose's");
    }
}

/// `loss()`: with only L_glo, the objective is lambda_2 * sum of squared mm errors / (c/2)^2 / B;
/// the reported terms are in mm^2, mm and cosines and the objective weighs them by the paper's
/// weights on that scale, L_app by its surrogate.
#[test]
fn the_objective_is_the_weighted_terms_on_the_half_cube_scale() {
    let mut c = config(JointLayout::Canonical21);
    let (bt, _) = batch_of(JointLayout::Canonical21, &c, Kind::Double);
    let half = bt.half_cube;
    let n = bt.input.size()[0] as f64;
    let gt = values(&bt.joints);
    let global: Vec<f64> =
        gt.iter().enumerate().map(|(i, v)| v / half + 0.02 * ((i % 7) as f64 - 3.0)).collect();
    let g = Tensor::from_slice(&global).view([n as i64, -1]);
    let sq: f64 = global.iter().zip(&gt).map(|(p, t)| (p * half - t).powi(2)).sum();
    let q = Tensor::from_slice(&[1.0f64, 0.0, 0.0, 0.0]).view([1, 4]).repeat([n as i64, 1]);
    let out = Outputs {
        local: (0..6).map(|_| None).collect(),
        quaternion: Some(q),
        global: Some(g.shallow_clone()),
        first_block: None,
    };
    (c.loss.local, c.loss.global, c.loss.appearance, c.loss.dynamics, c.loss.viewpoint) =
        (0.0, 4.0, 0.0, 0.0, 0.0);
    let l = loss(&out, &bt, &c.model, &c.loss);
    assert!((l.values().global - sq / n).abs() < 1e-9 * sq, "L_glo in mm^2 per sample");
    let objective = l.objective.double_value(&[]);
    assert!((objective - 4.0 * sq / n / (half * half)).abs() < 1e-12 * objective.max(1.0));
    // All terms: the objective is their weighted sum, with L_app's surrogate in its place.
    (c.loss.local, c.loss.global, c.loss.appearance, c.loss.dynamics, c.loss.viewpoint) =
        (0.0, 4.0, 3.0, 20.0, 0.5);
    let l = loss(&out, &bt, &c.model, &c.loss);
    let v = l.values();
    let pose_mm = g.view([n as i64, -1, 3]) * half;
    let (hinge, surrogate) = appearance(&pose_mm, &bt);
    assert!((v.appearance - hinge.double_value(&[]) / n).abs() < 1e-9);
    let unit = 1.0 / (half * half);
    let want = unit * (4.0 * v.global + 3.0 * surrogate.double_value(&[]) / n + 20.0 * v.dynamics)
        + 0.5 * v.viewpoint;
    let objective = l.objective.double_value(&[]);
    assert!((objective - want).abs() < 1e-9 * want.abs().max(1.0), "{objective} vs {want}");
    assert!(v.viewpoint > 0.0, "the identity is not these palms' viewpoint");
}

/// `loss.constrain`: `fused` puts L_app and L_dyn on the global pose; `branches` (the paper's
/// reading) sums L_app over every local head's own joints (a joint output by two heads counts
/// in each) and puts L_dyn on the local poses averaged joint by joint.
#[test]
fn the_constraints_act_on_the_pose_the_config_names() {
    use handtree_model::config::Constrained;
    use handtree_model::loss::dynamics;
    let mut c = config(JointLayout::Canonical21);
    let (bt, _) = batch_of(JointLayout::Canonical21, &c, Kind::Double);
    let (n, half) = (bt.input.size()[0], bt.half_cube);
    // Poses in front of the surface (violating L_app): the labels moved towards the camera,
    // each local head by its own amount, the global pose by another.
    let hand = JointLayout::Canonical21.hand();
    let towards = |pose: Tensor, mm: f64| {
        let shift = Tensor::from_slice(&[0.0, 0.0, -mm / half]).view([1, 1, 3]);
        (pose / half + shift).flatten(1, -1)
    };
    let vs = nn::VarStore::new(Device::Cpu);
    let shape = TreeNet::new(&vs.root(), &c.model).unwrap().forward(&bt.input.to_kind(Kind::Float), false);
    let local = shape
        .local
        .iter()
        .enumerate()
        .map(|(slot, l)| {
            l.as_ref().map(|_| {
                let joints = PARTS[slot].local_joints(hand, c.model.local_palm);
                let idx = Tensor::from_slice(&joints.iter().map(|&j| j as i64).collect::<Vec<_>>());
                towards(bt.joints.index_select(1, &idx), 10.0 + 5.0 * slot as f64)
            })
        })
        .collect();
    let out = Outputs {
        local,
        quaternion: None,
        global: Some(towards(bt.joints.shallow_clone(), 25.0)),
        first_block: None,
    };
    (c.loss.local, c.loss.global, c.loss.appearance, c.loss.dynamics, c.loss.viewpoint) =
        (0.0, 0.0, 3.0, 20.0, 0.0);
    let chains = JointLayout::Canonical21.hand().dynamics.unwrap();
    let p = c.loss.dynamics_params;
    let scalar = |t: Tensor| t.double_value(&[]) / n as f64;

    c.loss.constrain = Constrained::Fused;
    let fused = loss(&out, &bt, &c.model, &c.loss).values();
    let global_mm = out.global.as_ref().unwrap().view([n, -1, 3]) * half;
    assert!((fused.appearance - scalar(appearance(&global_mm, &bt).0)).abs() < 1e-9);
    assert!((fused.dynamics - scalar(dynamics(&global_mm, &chains, &bt.dynamics, &p))).abs() < 1e-9);

    c.loss.constrain = Constrained::Branches;
    let branches = loss(&out, &bt, &c.model, &c.loss).values();
    let per_head: f64 =
        out.local.iter().flatten().map(|l| scalar(appearance(&(l.view([n, -1, 3]) * half), &bt).0)).sum();
    let heads = out.local.iter().flatten().count();
    assert!(heads >= 5, "method 7 has a local head per finger branch: {heads}");
    assert!((branches.appearance - per_head).abs() < 1e-9, "{} vs {per_head}", branches.appearance);
    let local_mm = assemble_local(&out, &c.model).unwrap() * half;
    let want = scalar(dynamics(&local_mm, &chains, &bt.dynamics, &p));
    assert!((branches.dynamics - want).abs() < 1e-9);
    // Both poses violate L_app, by different amounts: the two readings give different numbers.
    assert!(fused.appearance > 0.0 && per_head > 0.0);
    assert!((branches.appearance - fused.appearance).abs() > 1.0, "{per_head} vs {}", fused.appearance);
}
