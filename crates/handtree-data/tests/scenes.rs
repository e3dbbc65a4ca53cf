//! The realistic scenes: what surrounds the hand, left hands that keep their labels' meaning,
//! and the depth-only hand centre finding the hand among a body, planes and nearer objects.

use handtree_core::{
    Candidates, CentreParams, CentreScratch, CropSpec, CropTransform, DepthImage, HandTracker, JOINT_COUNT,
    PixelBox, TrackerParams, estimate_centre, estimate_centre_with, hand_candidates_with, palm_centre,
};
use handtree_data::synth::render::SensorEffects;
use handtree_data::synth::{
    Chirality, HandSurface, Motion, SceneConfig, SensorModel, SynthConfig, Synthesizer,
};

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt()
}

/// Fraction of `n` frames whose depth-only centre lies within `mm` of the palm centre.
fn found(config: &SynthConfig, n: u64, mm: f64) -> f64 {
    let mut s = Synthesizer::new(config.clone());
    let camera = config.camera;
    let mut errors: Vec<f64> = (0..n)
        .map(|i| {
            let sample = s.generate(21, i);
            estimate_centre(s.depth(), &camera, &CentreParams::default())
                .map_or(f64::INFINITY, |c| distance(c, palm_centre(&sample.joints)))
        })
        .collect();
    errors.sort_by(f64::total_cmp);
    errors.iter().filter(|&&e| e <= mm).count() as f64 / n as f64
}

/// A body behind every hand and an object nearer the camera than the hand in every frame: the
/// coarse depth-only estimate (before the centre network refines it) still lands on the hand
/// in most frames. Measured 2026-12-20 (300 frames each, within 60 / 100 mm of the palm
/// centre): today's hand-only distribution 0.870 / 0.873; the hand with its arm alone in the
/// wide views 0.653 / 0.683; a body behind 0.837 / 0.900; a body and a nearer object 0.657 /
/// 0.793; the realistic mix 0.763 / 0.837. Before the rule for an arm from the camera's side
/// (2026-12-17): 0.87 / 0.87, 0.52 / 0.55, 0.69 / 0.73, 0.55 / 0.62, 0.62 / 0.67. The
/// thresholds sit below today's figures: a regression guard, and a reminder that the coarse
/// estimate is the weak step in scenes.
#[test]
fn the_centre_finds_the_hand_among_a_body_and_a_nearer_object() {
    let base = SynthConfig::realistic();
    let alone = SynthConfig { scene: SceneConfig::HAND_ONLY, ..base.clone() };
    let body = SynthConfig {
        scene: SceneConfig { body: 1.0, plane: 0.0, object: 0.0, second_hand: 0.0, ..SceneConfig::REALISTIC },
        ..base.clone()
    };
    let object = SynthConfig {
        scene: SceneConfig {
            body: 1.0,
            plane: 0.0,
            object: 1.0,
            object_in_front: 1.0,
            second_hand: 0.0,
            ..SceneConfig::REALISTIC
        },
        ..base.clone()
    };
    let today = SynthConfig::default();
    let n = 300;
    for (name, config, at_60, at_100) in [
        ("today's hand-only", &today, 0.82, 0.82),
        ("alone", &alone, 0.6, 0.63),
        ("body behind", &body, 0.77, 0.84),
        ("body + nearer object", &object, 0.6, 0.74),
        ("realistic", &base, 0.7, 0.78),
    ] {
        let (a, b) = (found(config, n, 60.0), found(config, n, 100.0));
        println!("hand found, {name}: {a:.3} within 60 mm, {b:.3} within 100 mm");
        assert!(a >= at_60 && b >= at_100, "{name}: {a} / {b}");
    }
}

/// Sequences of the realistic scenes with a body behind the hand and an object nearer the
/// camera in every frame, egocentric stretches included (as the replay `handtree live` is
/// measured on, docs/live.md): the tracker, fed its own centres (no centre network), holds the
/// hand about as often as the whole-frame estimate it detects with, and that estimate finds it.
/// Measured 2026-12-20 on streams 1, 2, 3 (300 frames each), frames within 30 mm of the palm
/// centre: the tracker 197 + 70 + 112, the estimate 181 + 67 + 118. Before (the tracker
/// following the centre of mass of the cube around its last centre, the estimate without the
/// rule for an arm from the camera's side): the tracker 0 + 69 + 0, the estimate 129 + 67 + 69.
/// The threshold is strict for a depth-only centre: the centre network refines it.
#[test]
fn the_tracker_holds_the_hand_as_the_estimate_finds_it() {
    let config = SynthConfig {
        motion: Motion::Sequence { keyframe_every: 45 },
        scene: SceneConfig {
            body: 1.0,
            object: 1.0,
            object_in_front: 1.0,
            second_hand: 0.0,
            ..SceneConfig::REALISTIC
        },
        ..SynthConfig::realistic()
    };
    let camera = config.camera;
    let (mut tracked, mut estimated, n) = (0, 0, 300);
    for seed in 1..=3 {
        let mut s = Synthesizer::new(config.clone());
        let mut tracker = HandTracker::new(TrackerParams::default());
        for i in 0..n {
            let truth = palm_centre(&s.generate(seed, i).joints);
            let within = |c: Option<[f64; 3]>| c.is_some_and(|c| distance(c, truth) <= 30.0);
            tracked += usize::from(within(tracker.locate(s.depth(), &camera).centre()));
            estimated +=
                usize::from(within(estimate_centre(s.depth(), &camera, &CentreParams::default()).ok()));
        }
    }
    println!("within 30 mm, 3 x {n} frames: the tracker {tracked}, the estimate alone {estimated}");
    assert!(tracked as f64 >= 0.9 * estimated as f64 && estimated >= 300, "{tracked} / {estimated}");
}

/// A left hand is the right hand mirrored: the thumb is still joints 1-4 and lies on the other
/// side of the palm (seen from the palm, a right thumb points one way, a left one the other).
#[test]
fn left_hands_keep_their_labels() {
    let config =
        SynthConfig { chirality: Chirality::Both, sensor: SensorEffects::NONE, ..SynthConfig::default() };
    let mut s = Synthesizer::new(config);
    let (mut left, mut right) = (0, 0);
    for i in 0..200 {
        let j = s.generate(5, i).joints;
        // The palm normal from the wrist's cross product of index and pinky MCP directions, and
        // on which side of the palm the thumb lies relative to it.
        let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
        let (index, pinky, thumb) = (sub(j[5], j[0]), sub(j[17], j[0]), sub(j[2], j[0]));
        let n = [
            index[1] * pinky[2] - index[2] * pinky[1],
            index[2] * pinky[0] - index[0] * pinky[2],
            index[0] * pinky[1] - index[1] * pinky[0],
        ];
        // Handedness: the sign of (index x pinky) . thumb flips between the two hands.
        let side = n[0] * thumb[0] + n[1] * thumb[1] + n[2] * thumb[2];
        if side > 0.0 {
            right += 1
        } else {
            left += 1
        }
        assert_eq!(j.len(), JOINT_COUNT);
    }
    println!("handedness sign: {right} one way, {left} the other");
    assert!(left > 60 && right > 60, "{left} / {right}");
}

/// Scene settings out of range are refused, naming the setting.
#[test]
fn scene_settings_out_of_range_are_refused() {
    let bad = SynthConfig {
        scene: SceneConfig { object: 2.0, ..SceneConfig::REALISTIC },
        ..SynthConfig::realistic()
    };
    assert!(bad.validate().unwrap_err().contains("scene.object"));
    assert!(SynthConfig::realistic().validate().is_ok() && SynthConfig::default().validate().is_ok());
}

/// The blended surface changes only the hand's seen surface: with no sensor effects, every
/// frame of a stream keeps its silhouette and labels, hand pixels move towards the camera
/// (never away) by no more than the stretch the renderer traces, and some of every frame's
/// creases are filled. (That the fillet stays within a quarter of its radius of the sharp solid
/// is tested on the renderer; along a ray into the gap between two touching fingers it reaches
/// 6 mm.)
#[test]
fn the_blended_surface_rounds_the_hand_alone() {
    let sharp = SynthConfig { sensor: SensorEffects::NONE, ..SynthConfig::realistic() };
    let blended = SynthConfig { surface: HandSurface::Blended { radius_mm: 8.0 }, ..sharp.clone() };
    let (mut a, mut b) = (Synthesizer::new(sharp), Synthesizer::new(blended));
    for i in 0..12 {
        let (la, lb) = (a.generate(5, i), b.generate(5, i));
        assert_eq!(la.joints, lb.joints, "frame {i}: the labels moved");
        let (da, db) = (a.depth().pixels(), b.depth().pixels());
        let mut filled = 0;
        for (&za, &zb) in da.iter().zip(db) {
            assert_eq!(za > 0.0, zb > 0.0, "frame {i}: the silhouette changed");
            assert!(zb <= za + 1e-3, "frame {i}: {za} pushed back to {zb}");
            // Never beyond the stretch the renderer traces (4 steps of 0.3 radius).
            assert!(za - zb < 4.0 * 0.3 * 8.0 * 1.1, "frame {i}: {za} -> {zb}");
            filled += usize::from(za - zb > 0.5);
        }
        assert!(filled > 20, "frame {i}: only {filled} pixels filled");
    }
    let bad = SynthConfig { surface: HandSurface::Blended { radius_mm: 0.0 }, ..SynthConfig::default() };
    assert!(bad.validate().unwrap_err().contains("surface.radius_mm"));
}

/// The crop box a training sample reads: the 250 mm cube around the palm centre (NYU's camera,
/// y up, as the training pipeline sees the synthetic frames).
fn crop_box(config: &SynthConfig, sample: &handtree_data::SynthSample) -> PixelBox {
    let spec = CropSpec { cube_mm: 250.0, size: 96 };
    let t = CropTransform::new(config.camera, palm_centre(&sample.joints), spec).unwrap();
    t.image_box(config.width, config.height)
}

/// Renders sample `i` of `config` whole and again only inside its crop box: returns both
/// frames and the box.
fn whole_and_part(s: &mut Synthesizer, i: u64) -> (DepthImage, DepthImage, PixelBox) {
    let config = s.config().clone();
    s.generate(8, i);
    let whole = s.depth().clone();
    let mut asked = None;
    let sample = s.generate_within(8, i, &mut |sample| {
        asked = Some(crop_box(&config, sample));
        asked
    });
    let part = s.depth().clone();
    assert_eq!(Some(crop_box(&config, &sample)), asked);
    (whole, part, asked.unwrap())
}

/// A frame rendered only where its crop reads has, there, exactly the whole frame's depths
/// (walls, body, objects, the blended hand's fillets included), and nothing beyond the few
/// pixels around the box that sensor effects read.
#[test]
fn a_frame_rendered_in_part_is_the_whole_frame_there() {
    for surface in [HandSurface::Capsules, HandSurface::Blended { radius_mm: 8.0 }] {
        let config = SynthConfig { sensor: SensorEffects::NONE, surface, ..SynthConfig::realistic() };
        let mut s = Synthesizer::new(config.clone());
        let (mut inside, mut empty_outside) = (0usize, 0usize);
        for i in 0..24 {
            let (whole, part, b) = whole_and_part(&mut s, i);
            let near = b.widened(SensorModel::REACH_PX, PixelBox::whole(config.width, config.height));
            for v in 0..config.height {
                for u in 0..config.width {
                    let (w, p) = (whole.at(u, v), part.at(u, v));
                    if (b.u0..b.u1).contains(&u) && (b.v0..b.v1).contains(&v) {
                        assert_eq!(w.to_bits(), p.to_bits(), "{surface:?}, frame {i}, pixel ({u}, {v})");
                        inside += usize::from(w > 0.0);
                    } else if !((near.u0..near.u1).contains(&u) && (near.v0..near.v1).contains(&v)) {
                        assert_eq!(p, 0.0, "{surface:?}, frame {i}: ({u}, {v}) drawn outside the window");
                        empty_outside += usize::from(w > 0.0);
                    }
                }
            }
        }
        // Scenes: the crop is full of readings, and most of the frame's lie outside it.
        assert!(inside > 24 * 3000, "{surface:?}: {inside} readings inside");
        assert!(empty_outside > inside, "{surface:?}: {empty_outside} readings left out");
    }
}

/// Sensor models that read neighbours and cast shadows see, in the crop, what they see in the
/// whole frame: a structured-light camera's shadows (cast along each row from the emitter's
/// side, possibly from outside the box) fall on the same pixels, and the depths differ by the
/// noise alone.
#[test]
fn sensor_models_make_the_same_shadows_in_part() {
    let config = SynthConfig::realistic().with_sensor(SensorModel::KinectV1);
    let mut s = Synthesizer::new(config.clone());
    let (mut shadowed, mut diff, mut n) = (0usize, 0.0f64, 0usize);
    for i in 0..16 {
        let (whole, part, b) = whole_and_part(&mut s, i);
        for v in b.v0..b.v1 {
            for u in b.u0..b.u1 {
                let (w, p) = (whole.at(u, v), part.at(u, v));
                assert_eq!(w > 0.0, p > 0.0, "frame {i}, pixel ({u}, {v}): {w} vs {p}");
                if w > 0.0 {
                    diff += (w - p).abs() as f64;
                    n += 1;
                } else {
                    shadowed += 1;
                }
            }
        }
    }
    assert!(shadowed > 1000, "{shadowed} pixels without a reading");
    let mean = diff / n as f64;
    assert!(mean > 0.1 && mean < 3.0, "mean difference {mean} mm: the noise alone");
}

/// The depth-only estimate with its buffers kept from frame to frame (as the live tracker keeps
/// them) is the estimate made afresh, bit for bit, over scenes, hands alone and frames of
/// another size in turn.
#[test]
fn the_estimate_reusing_its_buffers_is_the_estimate() {
    let configs = [
        SynthConfig::realistic(),
        SynthConfig::default(),
        SynthConfig::realistic().with_sensor(SensorModel::TimeOfFlight),
    ];
    let mut synths: Vec<Synthesizer> = configs.iter().map(|c| Synthesizer::new(c.clone())).collect();
    let mut scratch = CentreScratch::default();
    let mut found = 0;
    for i in 0..36u64 {
        let k = (i % 3) as usize;
        synths[k].generate(13, i);
        let (depth, camera) = (synths[k].depth(), configs[k].camera);
        let fresh = estimate_centre(depth, &camera, &CentreParams::default());
        let reused = estimate_centre_with(depth, &camera, &CentreParams::default(), &mut scratch);
        assert_eq!(fresh, reused, "frame {i}");
        found += usize::from(fresh.is_ok());
    }
    assert!(found > 30, "{found} of 36 frames with a centre");
}

/// The places within the blobs (`Candidates::ends`) after four blob centres: the blob centres
/// come first, unchanged; at most six places in all; and some place lies within 60 mm of the
/// palm centre in more realistic frames than eight blob centres reach. Measured 2026-12-23 on
/// 1000 frames of another stream (the `candidates` example): 884 against 821 (four blob centres
/// alone: 817); on these 300, 261 against 240.
#[test]
fn places_within_the_blobs_find_hands_their_centres_miss() {
    let config = SynthConfig::realistic();
    let mut s = Synthesizer::new(config.clone());
    let (p, mut scratch) = (CentreParams::default(), CentreScratch::default());
    let (mut with_ends, mut eight) = (0, 0);
    let within = |cands: &[[f64; 3]], palm: [f64; 3]| cands.iter().any(|&c| distance(c, palm) <= 60.0);
    for i in 0..300 {
        let sample = s.generate(21, 0x5CE0_0000 + i);
        let palm = palm_centre(&sample.joints);
        let blobs = hand_candidates_with(s.depth(), &config.camera, &p, &mut scratch, Candidates::blobs(4));
        let all = hand_candidates_with(
            s.depth(),
            &config.camera,
            &p,
            &mut scratch,
            Candidates { blobs: 4, ends: 2 },
        );
        assert_eq!(all[..blobs.len()], blobs[..], "frame {i}: the blob centres come first, unchanged");
        assert!(all.len() <= 6, "frame {i}: {} places", all.len());
        with_ends += usize::from(within(&all, palm));
        eight += usize::from(within(
            &hand_candidates_with(s.depth(), &config.camera, &p, &mut scratch, Candidates::blobs(8)),
            palm,
        ));
    }
    eprintln!(
        "within 60 mm of 300: four blob centres and places to six {with_ends}, eight blob centres {eight}"
    );
    assert!(
        with_ends >= eight + 9,
        "within 60 mm: four blobs and two places {with_ends}, eight blobs {eight}"
    );
}

/// `sensor_models_share` splits a stream between the camera models and the default effects:
/// each frame is the one the models alone or the effects alone would give, both kinds occur at
/// an even share, a share of 0 is the effects' stream and a share of 1 the models'.
#[test]
fn a_share_of_the_frames_goes_through_the_sensor_models() {
    let models = vec![SensorModel::KinectV1, SensorModel::TimeOfFlight];
    let effects = SynthConfig::realistic();
    let through = SynthConfig { sensor_models: models.clone(), ..effects.clone() };
    let depths = |config: SynthConfig| -> Vec<Vec<f32>> {
        let mut s = Synthesizer::new(config);
        (0..24u64)
            .map(|i| {
                s.generate(5, i);
                s.depth().pixels().to_vec()
            })
            .collect()
    };
    let (plain, modelled) = (depths(effects.clone()), depths(through.clone()));
    let shared = |share: f64| depths(SynthConfig { sensor_models_share: share, ..through.clone() });
    assert_eq!(shared(0.0), plain, "a share of 0: the effects alone");
    assert_eq!(shared(1.0), modelled, "a share of 1: the models alone");
    let half = shared(0.5);
    let (mut by_models, mut by_effects) = (0, 0);
    for (i, frame) in half.iter().enumerate() {
        assert_ne!(plain[i], modelled[i], "frame {i}: the two streams differ");
        match (*frame == plain[i], *frame == modelled[i]) {
            (true, false) => by_effects += 1,
            (false, true) => by_models += 1,
            _ => panic!("frame {i} is neither stream's"),
        }
    }
    assert!(by_models >= 6 && by_effects >= 6, "{by_models} through the models, {by_effects} not");
    // Out of range, or with no models to share with: refused by name.
    for (bad, needle) in
        [(1.5, "sensor_models_share must be a share in [0, 1], got 1.5"), (f64::NAN, "got NaN")]
    {
        let err = SynthConfig { sensor_models_share: bad, ..through.clone() }.validate().unwrap_err();
        assert!(err.contains(needle), "{err}");
    }
    let err = SynthConfig { sensor_models_share: 0.5, ..effects }.validate().unwrap_err();
    assert!(err.contains("needs sensor_models"), "{err}");
}
