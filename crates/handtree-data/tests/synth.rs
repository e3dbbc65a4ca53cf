//! The synthetic renderer: geometry it must respect, determinism, joint limits and shapes, and
//! the NYU-format disk output read back by the NYU reader.

use handtree_core::Rng;
use handtree_core::{Finger, JOINT_COUNT};
use handtree_data::synth::hand_model::{self, HandPose, LIMITS};
use handtree_data::synth::pose_sampler::{
    Gesture, PoseMix, ShapeRange, ViewRange, sample_pose, sample_shape,
};
use handtree_data::synth::writer::write_split;
use handtree_data::{FrameSource, NyuDir, SynthConfig, Synthesizer};
use proptest::prelude::*;

fn exact(view: ViewRange) -> SynthConfig {
    SynthConfig { sensor: handtree_data::synth::render::SensorEffects::NONE, view, ..SynthConfig::default() }
}

/// With the exact z-buffer, the surface seen at every joint's pixel lies in front of the joint
/// (joints are inside the flesh); visible joints have their own flesh there.
#[test]
fn surface_lies_in_front_of_every_joint() {
    for view in [ViewRange::default(), ViewRange::Sphere] {
        let mut s = Synthesizer::new(exact(view));
        let (mut joints, mut hidden) = (0usize, 0usize);
        for i in 0..300 {
            let sample = s.generate(11, i);
            for (j, uvd) in sample.uvd.iter().enumerate() {
                let (u, v) = (uvd[0].round() as i64, uvd[1].round() as i64);
                let Some(surface) = s.depth().get(u, v) else { continue };
                assert!(surface > 0.0, "sample {i} joint {j}: no surface at its pixel");
                assert!(
                    (surface as f64) < uvd[2],
                    "sample {i} joint {j}: surface {surface} behind joint {}",
                    uvd[2]
                );
                joints += 1;
                hidden += usize::from(!sample.visible[j]);
            }
        }
        let fraction = hidden as f64 / joints as f64;
        println!("{view:?}: {:.1} % of {joints} joints self-occluded", 100.0 * fraction);
        assert!((0.05..0.7).contains(&fraction), "{fraction}");
    }
}

/// A sequence is one hand moving smoothly: consecutive frames move its joints by millimetres
/// (independent frames by a hand's size), its bones keep their lengths (one shape), it passes
/// through different poses, and any frame can be rendered alone (deterministic in the index).
#[test]
fn a_sequence_moves_one_hand_smoothly() {
    let motion = handtree_data::synth::Motion::Sequence { keyframe_every: 45 };
    let config = SynthConfig { motion, ..exact(ViewRange::default()) };
    let mut s = Synthesizer::new(config.clone());
    let frames: Vec<_> = (0..200u64).map(|i| s.generate(3, i)).collect();
    let step = |a: &[[f64; 3]; JOINT_COUNT], b: &[[f64; 3]; JOINT_COUNT]| {
        a.iter()
            .zip(b)
            .map(|(p, q)| (0..3).map(|d| (p[d] - q[d]).powi(2)).sum::<f64>().sqrt())
            .fold(0.0, f64::max)
    };
    let largest = frames.windows(2).map(|w| step(&w[0].joints, &w[1].joints)).fold(0.0, f64::max);
    assert!(largest < 30.0, "a joint jumped {largest:.1} mm between frames");
    let mut independent = Synthesizer::new(exact(ViewRange::default()));
    let (a, b) = (independent.generate(3, 0), independent.generate(3, 1));
    assert!(step(&a.joints, &b.joints) > 60.0, "independent frames are different hands");
    let travelled = step(&frames[0].joints, &frames[90].joints);
    assert!(travelled > 40.0, "the hand hardly moved: {travelled:.1} mm in 90 frames");
    let bone = |f: &handtree_data::synth::SynthSample| {
        let (p, q) = (f.joints[0], f.joints[1]);
        (0..3).map(|d| (p[d] - q[d]).powi(2)).sum::<f64>().sqrt()
    };
    assert!(frames.iter().all(|f| (bone(f) - bone(&frames[0])).abs() < 1e-6), "the shape changed");
    assert!(frames.iter().all(|f| f.pose.within_limits()));
    let mut alone = Synthesizer::new(config);
    assert_eq!(alone.generate(3, 137), frames[137]);
}

#[test]
fn same_seed_same_images_bit_for_bit() {
    let config = SynthConfig::default();
    let (mut a, mut b) = (Synthesizer::new(config.clone()), Synthesizer::new(config));
    // b renders other frames first: the output depends on (seed, index) only.
    b.generate(5, 99);
    for i in [0u64, 7, 3] {
        let (sa, sb) = (a.generate(5, i), b.generate(5, i));
        assert_eq!(sa, sb);
        let (pa, pb) = (a.depth().pixels(), b.depth().pixels());
        assert!(pa.iter().zip(pb).all(|(x, y)| x.to_bits() == y.to_bits()), "frame {i} differs");
    }
    let other = a.generate(6, 3);
    assert_ne!(other.joints, b.generate(5, 3).joints);
}

#[test]
fn disk_output_reads_back_through_the_nyu_reader() {
    let dir = tempfile::tempdir().unwrap();
    let config = SynthConfig::default();
    let summary = write_split(dir.path(), &config, 3, 6, &|_| {}).unwrap();
    let set = NyuDir::open(dir.path(), 0).unwrap();
    assert_eq!(set.len(), 6);
    let mut s = Synthesizer::new(config);
    for i in 0..6 {
        let sample = s.generate(3, i as u64);
        let frame = set.load(i).unwrap();
        assert_eq!(frame.depth, *s.depth(), "frame {i}");
        assert_eq!(frame.joints, sample.joints.to_vec());
        assert_eq!(set.labels.uvd(0, i), &sample.uvd[..]);
        assert_eq!(summary.samples[i], sample);
    }
}

#[test]
fn gestures_are_within_limits_and_look_like_themselves() {
    for g in Gesture::ALL {
        assert!(HandPose::from_degrees(g.degrees()).within_limits(), "{g:?}");
    }
    let j = hand_model::joints(&Default::default(), &HandPose::from_degrees(Gesture::Point.degrees()));
    let reach = |f: Finger| (j[f.chain()[3]] - j[0]).norm();
    assert!(reach(Finger::Index) > reach(Finger::Middle) + 40.0, "pointing index must stand out");
    let j = hand_model::joints(&Default::default(), &HandPose::from_degrees(Gesture::Pinch.degrees()));
    let gap = (j[Finger::Thumb.chain()[3]] - j[Finger::Index.chain()[3]]).norm();
    assert!(gap < 35.0, "pinch: thumb and index tips {gap} mm apart");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    #[test]
    fn sampled_poses_respect_joint_limits(seed in any::<u64>()) {
        let pose = sample_pose(&mut Rng::new(seed), &PoseMix::default());
        prop_assert!(pose.within_limits());
        for (a, l) in pose.angles.iter().zip(&LIMITS) {
            prop_assert!(a.to_degrees() >= l.min_deg - 1e-6 && a.to_degrees() <= l.max_deg + 1e-6, "{}", l.name);
        }
    }

    #[test]
    fn bone_lengths_stay_within_the_scale_range(seed in any::<u64>()) {
        let range = ShapeRange::default();
        let mut rng = Rng::new(seed);
        let shape = sample_shape(&mut rng, &range);
        let pose = sample_pose(&mut rng, &PoseMix::default());
        let j = hand_model::joints(&shape, &pose);
        for f in Finger::ALL {
            let c = f.chain();
            for k in 0..3 {
                let ratio = (j[c[k + 1]] - j[c[k]]).norm() / hand_model::BONES[f as usize][k];
                prop_assert!(ratio >= range.fingers[0] - 1e-9 && ratio <= range.fingers[1] + 1e-9, "{f:?} bone {k}: {ratio}");
            }
        }
        prop_assert!(shape.palm >= range.palm[0] && shape.palm <= range.palm[1]);
        prop_assert_eq!(j.len(), JOINT_COUNT);
    }
}

/// The wrist's anatomical range bends the forearm the way each name says (hand frame: x towards
/// the thumb, z out of the palm): flexed, the forearm leans to the palm's side; extended, to the
/// back; deviated radially, towards the thumb. Every draw lies within its limits.
#[test]
fn the_anatomical_wrist_bends_each_way_within_its_limits() {
    use handtree_data::synth::pose_sampler::WristRange;
    let WristRange::Anatomical(l) = WristRange::ANATOMICAL else { panic!("not per direction") };
    let bent = |flex_ext: f64, deviation: f64| {
        let shape = hand_model::HandShape {
            wrist: [flex_ext.to_radians(), deviation.to_radians()],
            ..Default::default()
        };
        hand_model::forearm_direction(&shape)
    };
    assert!(bent(-l.flexion, 0.0).z > 0.9, "flexed: {:?}", bent(-l.flexion, 0.0));
    assert!(bent(l.extension, 0.0).z < -0.9, "extended: {:?}", bent(l.extension, 0.0));
    assert!(bent(0.0, l.radial).x > 0.3, "radial: {:?}", bent(0.0, l.radial));
    assert!(bent(0.0, -l.ulnar).x < -0.45, "ulnar: {:?}", bent(0.0, -l.ulnar));

    let mut rng = Rng::new(5);
    let (mut most_flexed, mut most_extended) = (0.0f64, 0.0f64);
    for _ in 0..2000 {
        let [fe, dev] = WristRange::ANATOMICAL.sample(&mut rng).map(f64::to_degrees);
        assert!((-l.flexion..=l.extension).contains(&fe) && (-l.ulnar..=l.radial).contains(&dev));
        (most_flexed, most_extended) = (most_flexed.min(fe), most_extended.max(fe));
    }
    assert!(most_flexed < -75.0 && most_extended > 65.0, "{most_flexed} {most_extended}");

    // The symmetric range draws what it drew before the anatomical one existed.
    let (mut a, mut b) = (Rng::new(9), Rng::new(9));
    let d = 30.0;
    let before = [b.uniform(-d, d).to_radians(), b.uniform(-d, d).to_radians() * 0.5];
    assert_eq!(WristRange::Symmetric(d).sample(&mut a), before);
}

/// A configuration file says the wrist either way: a number (every run folder before the
/// anatomical range, written back as a number) or a limit per direction; out of range is refused
/// naming the limit.
#[test]
fn the_wrist_range_reads_as_a_number_or_per_direction() {
    use handtree_data::synth::pose_sampler::WristRange;
    let old: ShapeRange = toml::from_str("wrist_deg = 30.0").unwrap();
    assert_eq!(old.wrist_deg, WristRange::Symmetric(30.0));
    assert!(toml::to_string(&old).unwrap().contains("wrist_deg = 30.0"));
    let new: ShapeRange =
        toml::from_str("wrist_deg = { flexion = 80.0, extension = 70.0, radial = 20.0, ulnar = 30.0 }")
            .unwrap();
    assert_eq!(new.wrist_deg, WristRange::ANATOMICAL);
    let back: ShapeRange = toml::from_str(&toml::to_string(&new).unwrap()).unwrap();
    assert_eq!(back, new);
    assert!(toml::from_str::<ShapeRange>("wrist_deg = { flexion = 80.0 }").is_err());

    let mut config = SynthConfig::default();
    config.shape.wrist_deg = WristRange::Anatomical(handtree_data::synth::pose_sampler::WristLimits {
        flexion: 120.0,
        extension: 70.0,
        radial: 20.0,
        ulnar: 30.0,
    });
    let err = config.validate().unwrap_err();
    assert!(err.contains("wrist_deg.flexion") && err.contains("120"), "{err}");
    config.shape.wrist_deg = WristRange::Symmetric(f64::NAN);
    assert!(config.validate().unwrap_err().contains("shape.wrist_deg"));
}
