//! Every joint layout through the network and the loss: the local poses and the global pose
//! have the layout's joints, the palm viewpoint uses its palm joints, L_dyn acts only where the
//! layout has four-joint fingers, the objective is finite and back-propagates, and the palm from
//! the viewpoint (method 7) replaces exactly the layout's palm joints.

use handtree_core::{Crop, CropSpec, CropTransform, JointLayout, PalmTemplate};
use handtree_data::synth::layouts::labels_in;
use handtree_data::{SynthConfig, Synthesizer};
use handtree_model::batch::{BatchData, BatchTensors, SampleScratch, write_sample};
use handtree_model::config::{Preset, RunConfig, Variant};
use handtree_model::loss::{final_pose, loss};
use handtree_model::network::{PARTS, TreeNet};
use tch::{Device, Kind, Tensor, nn};

#[test]
fn every_layout_trains_through_the_network_and_the_loss() {
    let mut synth = Synthesizer::new(SynthConfig::default());
    let samples: Vec<_> = (0..3).map(|i| (synth.generate(8, i), synth.depth().clone())).collect();
    for layout in JointLayout::ALL {
        let hand = layout.hand();
        let mut c = RunConfig::preset(Preset::Tiny).with_variant(Variant::M7Palm).unwrap();
        c.model.joints = layout;
        c.validate().unwrap();
        let spec = CropSpec { cube_mm: c.model.cube_mm, size: c.model.input_size };
        let labels: Vec<Vec<[f64; 3]>> = samples.iter().map(|(s, _)| labels_in(layout, &s.joints)).collect();
        let palms: Vec<Vec<[f64; 3]>> = labels.iter().map(|l| hand.palm_of(l)).collect();
        let template = PalmTemplate::mean_of(&palms);
        let mut batch = BatchData::new(samples.len(), spec.size, spec.cube_mm, hand.len());
        for (b, ((_, depth), l)) in samples.iter().zip(&labels).enumerate() {
            let t = CropTransform::new(SynthConfig::default().camera, hand.palm_centre(l), spec).unwrap();
            let crop = Crop::new(depth, t);
            let dynamics = &c.loss.dynamics_params;
            write_sample(&mut batch, b, &crop, hand, l, dynamics, &template, &mut SampleScratch::default());
        }
        let bt = BatchTensors::new(&batch, Device::Cpu, Kind::Float);
        let vs = nn::VarStore::new(Device::Cpu);
        let net = TreeNet::new(&vs.root(), &c.model).unwrap();
        let out = net.forward(&bt.input, true);
        let n = samples.len() as i64;
        assert_eq!(out.global.as_ref().unwrap().size(), [n, 3 * hand.len() as i64], "{layout}");
        for (slot, local) in out.local.iter().enumerate() {
            if let Some(l) = local {
                let joints = PARTS[slot].local_joints(hand, c.model.local_palm).len() as i64;
                assert_eq!(l.size(), [n, 3 * joints], "{layout} {}", PARTS[slot].name());
            }
        }
        let l = loss(&out, &bt, &c.model, &c.loss);
        let v = l.values();
        assert!(v.total.is_finite() && v.total > 0.0, "{layout}: {v:?}");
        // L_dyn's targets are "free" where the layout has no four-joint fingers: no loss.
        if hand.dynamics.is_none() {
            assert_eq!(v.dynamics, 0.0, "{layout}");
        }
        l.objective.backward();
        let grads: f64 =
            vs.trainable_variables().iter().map(|t| t.grad().abs().sum(Kind::Double).double_value(&[])).sum();
        assert!(grads.is_finite() && grads > 0.0, "{layout}");
        // Method 7: only the palm joints come from the viewpoint.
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
            assert!(!moved(j) || hand.palm.contains(&j), "{layout}: joint {j} changed");
        }
        assert!(hand.palm.iter().all(|&j| moved(j)), "{layout}: the palm comes from the viewpoint");
    }
}
