//! Crops turned upright: every in-plane rotation of a hand made one, so that the network need not
//! learn them all (the orientation normalisation of point-cloud methods such as Hand PointNet's
//! oriented box, here reduced to the crop's plane). The arm is found where the hand's blob leaves
//! the cube's inscribed circle, from the depth alone, and the crop is rolled
//! ([`Crop::roll_in_place`]) so that the arm leaves it at the bottom. Training and inference turn
//! their crops by the same function; predictions come back to the camera through the crop's
//! transform.

use std::cell::RefCell;
use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::crop::Crop;

/// How the network's crops are turned in their plane before it reads them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CropRoll {
    /// As the camera sees the hand (runs from before the setting).
    #[default]
    AsSeen,
    /// Turned so that the arm leaves the crop at its bottom (+v); a crop whose arm is not found
    /// stays as seen. The arm is the mean direction of every pixel where the hand's blob
    /// crosses the ring ([`ArmEstimate::AllCrossings`]).
    ArmDown,
    /// As [`CropRoll::ArmDown`], with the arm taken as the crossing of the ring that holds the
    /// most pixels ([`ArmEstimate::WidestCrossing`]): fingers or a thumb that reach the ring
    /// no longer pull the direction towards them.
    ArmDownWidest,
}

/// How the arm's direction is read from the pixels where the hand's blob crosses the ring.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArmEstimate {
    /// The mean direction of all of them: biased towards any finger that reaches the ring (a
    /// spread hand's fingertips lie 100-120 mm from the palm centre, the ring 112-150 mm).
    AllCrossings,
    /// The mean direction of the crossing (a run of neighbouring angles, 5 degrees each, with
    /// pixels in every one) that holds the most pixels: the arm, 55-65 mm across at the wrist
    /// where a finger is 15-20 mm.
    WidestCrossing,
}

impl CropRoll {
    /// The estimate of the arm this roll turns by; `None` for crops as seen.
    pub fn arm_estimate(self) -> Option<ArmEstimate> {
        match self {
            CropRoll::AsSeen => None,
            CropRoll::ArmDown => Some(ArmEstimate::AllCrossings),
            CropRoll::ArmDownWidest => Some(ArmEstimate::WidestCrossing),
        }
    }
}

/// Angular bins of the ring (5 degrees each) among which crossings are told apart.
const BINS: usize = 72;

/// Where the arm is looked for: the ring between these fractions of the crop's half side.
const RING: [f64; 2] = [0.75, 1.0];
/// Neighbouring pixels of one surface differ by less than this (mm): the blob stops at a jump
/// (a hand 150 mm in front of a body).
const SURFACE_STEP_MM: f32 = 25.0;
/// The fewest ring pixels (fraction of the crop's pixels) that make an arm.
const MIN_RING_FRACTION: f64 = 0.002;
/// The ring pixels' unit directions must agree this much (length of their mean): a blob that
/// fills the ring all round (a wall) has no direction.
const MIN_AGREEMENT: f64 = 0.3;

/// Buffers of the turn, per thread, so that turning allocates nothing after warm-up.
struct Scratch {
    seen: Vec<bool>,
    queue: VecDeque<usize>,
    spare: Option<Crop>,
}

thread_local! {
    static SCRATCH: RefCell<Option<Scratch>> = const { RefCell::new(None) };
}

/// The direction (radians, in crop pixels from +u towards +v) in which the hand's blob leaves
/// the crop's inscribed circle: the arm. The blob is the surface connected to the hand pixel
/// nearest the centre (steps under 25 mm); `None` where it reaches the ring too little, or all
/// round.
pub fn arm_direction(crop: &Crop, estimate: ArmEstimate) -> Option<f64> {
    with_scratch(|s| arm_direction_with(crop, estimate, &mut s.seen, &mut s.queue))
}

/// Turns `crop` as `roll` says (see [`CropRoll`]); returns the pixel turn applied (radians, 0
/// where none). A crop that was already rolled is turned further, from the view it shows.
pub fn turn(crop: &mut Crop, roll: CropRoll) -> f64 {
    turn_by(crop, roll, 0.0)
}

/// [`turn`], then `extra` radians more in the crop's pixels (from +u towards +v), in one
/// resampling: the further views of a test-time turn (`ModelConfig::turns_deg` of the model
/// crate). A crop whose arm is not found, or a roll of `as_seen`, is turned by `extra` alone.
/// Returns the pixel turn applied, `extra` included.
pub fn turn_by(crop: &mut Crop, roll: CropRoll, extra: f64) -> f64 {
    let arm = arm_turn(crop, roll);
    roll_by(crop, arm, extra)
}

/// The pixel turn (radians, from +u towards +v) that brings the arm of `crop` to its bottom as
/// `roll` says; `None` where the roll is `as_seen` or no arm is found. Found once, it turns every
/// test-time view of one crop ([`roll_by`]), so the arm is searched once per crop, not per view.
pub fn arm_turn(crop: &Crop, roll: CropRoll) -> Option<f64> {
    let estimate = roll.arm_estimate()?;
    // Turn the arm to +v (pi/2).
    with_scratch(|s| arm_direction_with(crop, estimate, &mut s.seen, &mut s.queue))
        .map(|arm| std::f64::consts::FRAC_PI_2 - arm)
}

/// Turns `crop` by `arm` (from [`arm_turn`] of this crop as it is) and `extra` radians more, in
/// one resampling; returns the pixel turn applied. `turn_by(crop, roll, extra)` is
/// `roll_by(crop, arm_turn(crop, roll), extra)`, to the bit.
pub fn roll_by(crop: &mut Crop, arm: Option<f64>, extra: f64) -> f64 {
    let mut turn = arm.unwrap_or(0.0) + extra;
    if turn == 0.0 && arm.is_none() {
        return 0.0;
    }
    // The turn in the range (-pi, pi].
    if turn > std::f64::consts::PI {
        turn -= std::f64::consts::TAU;
    } else if turn <= -std::f64::consts::PI {
        turn += std::f64::consts::TAU;
    }
    let roll = crop.transform().roll() + crop.transform().roll_for_pixel_turn(turn);
    with_scratch(|s| crop.roll_in_place(roll, s.spare.get_or_insert_with(|| crop.clone())));
    turn
}

fn with_scratch<T>(f: impl FnOnce(&mut Scratch) -> T) -> T {
    SCRATCH.with(|cell| {
        let mut cell = cell.borrow_mut();
        f(cell.get_or_insert_with(|| Scratch { seen: Vec::new(), queue: VecDeque::new(), spare: None }))
    })
}

fn arm_direction_with(
    crop: &Crop,
    estimate: ArmEstimate,
    seen: &mut Vec<bool>,
    queue: &mut VecDeque<usize>,
) -> Option<f64> {
    let s = crop.size();
    let (depth, hand) = (crop.depth(), crop.hand_mask());
    let half = s as f64 / 2.0;
    let centre = (s as f64 - 1.0) / 2.0;
    let radius2 = |p: usize| {
        let (du, dv) = ((p % s) as f64 - centre, (p / s) as f64 - centre);
        du * du + dv * dv
    };
    // Seed: the hand pixel nearest the centre, within an eighth of the side.
    let reach = (s / 8).max(1);
    let lo = (s / 2).saturating_sub(reach);
    let hi = (s / 2 + reach).min(s);
    let seed = (lo..hi)
        .flat_map(|j| (lo..hi).map(move |i| j * s + i))
        .filter(|&p| hand[p])
        .min_by(|&a, &b| radius2(a).total_cmp(&radius2(b)))?;
    seen.clear();
    seen.resize(s * s, false);
    queue.clear();
    seen[seed] = true;
    queue.push_back(seed);
    let (inner, outer) = ((RING[0] * half).powi(2), (RING[1] * half).powi(2));
    // The sums of the crossing pixels' unit directions and their count, over the whole ring (in
    // the order the blob is walked, as runs before the widest estimate were turned) and, for
    // that estimate, per angular bin.
    let mut all = (0.0f64, 0.0f64, 0usize);
    let mut bins = [(0.0f64, 0.0f64, 0usize); BINS];
    while let Some(p) = queue.pop_front() {
        let r2 = radius2(p);
        if r2 >= inner && r2 <= outer {
            let r = r2.sqrt();
            let (u, v) = (((p % s) as f64 - centre) / r, ((p / s) as f64 - centre) / r);
            all = (all.0 + u, all.1 + v, all.2 + 1);
            if estimate == ArmEstimate::WidestCrossing {
                let turns = v.atan2(u) / std::f64::consts::TAU + 0.5; // [0, 1]
                let bin = &mut bins[((turns * BINS as f64) as usize).min(BINS - 1)];
                (bin.0, bin.1, bin.2) = (bin.0 + u, bin.1 + v, bin.2 + 1);
            }
        }
        let (i, j) = (p % s, p / s);
        let neighbours = [
            (i > 0).then(|| p - 1),
            (i + 1 < s).then(|| p + 1),
            (j > 0).then(|| p - s),
            (j + 1 < s).then(|| p + s),
        ];
        for q in neighbours.into_iter().flatten() {
            if !seen[q] && hand[q] && (depth[q] - depth[p]).abs() < SURFACE_STEP_MM {
                seen[q] = true;
                queue.push_back(q);
            }
        }
    }
    let (sum_u, sum_v, count) = match estimate {
        ArmEstimate::AllCrossings => all,
        ArmEstimate::WidestCrossing => widest_crossing(&bins).unwrap_or(all),
    };
    let enough = (MIN_RING_FRACTION * (s * s) as f64).max(4.0);
    let agreement = (sum_u * sum_u + sum_v * sum_v).sqrt() / count.max(1) as f64;
    (count as f64 >= enough && agreement >= MIN_AGREEMENT).then(|| sum_v.atan2(sum_u))
}

/// The sums of the run of consecutive occupied bins (around the circle) holding the most
/// pixels; `None` where every bin is occupied (a blob that fills the ring all round: the whole
/// ring then, whose directions cancel).
fn widest_crossing(bins: &[(f64, f64, usize); BINS]) -> Option<(f64, f64, usize)> {
    let empty = bins.iter().position(|b| b.2 == 0)?;
    // From an empty bin once round: every run starts after an empty bin and ends before one.
    let (mut best, mut run) = ((0.0, 0.0, 0), (0.0, 0.0, 0));
    for k in 1..=BINS {
        let b = bins[(empty + k) % BINS];
        if b.2 == 0 {
            run = (0.0, 0.0, 0);
        } else {
            run = (run.0 + b.0, run.1 + b.1, run.2 + b.2);
            if run.2 > best.2 {
                best = run;
            }
        }
    }
    Some(best)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{CameraIntrinsics, CropSpec, CropTransform, DepthImage};

    /// A frame with a palm disc at `centre` and an arm from it in image direction `angle`
    /// (radians from +u towards +v), a body plane 300 mm behind.
    fn frame(camera: &CameraIntrinsics, centre: [f64; 3], angle: f64, body: bool) -> DepthImage {
        let (w, h) = (640, 480);
        let mut img = DepthImage::zeros(w, h);
        let [mu, mv, _] = camera.xyz_to_uvd(centre);
        let px_per_mm = camera.fx.abs() / centre[2];
        let (du, dv) = (angle.cos(), angle.sin());
        for v in 0..h {
            for u in 0..w {
                let (x, y) = (u as f64 - mu, v as f64 - mv);
                let along = x * du + y * dv;
                let across = (-x * dv + y * du).abs();
                let palm = (x * x + y * y).sqrt() < 45.0 * px_per_mm;
                let arm = along > 0.0 && across < 30.0 * px_per_mm;
                let d = if palm || arm {
                    centre[2] + along.max(0.0) / px_per_mm * 0.1
                } else if body {
                    centre[2] + 300.0
                } else {
                    0.0
                };
                img.pixels_mut()[v * w + u] = d as f32;
            }
        }
        img
    }

    #[test]
    fn finds_the_arm_in_any_direction_and_turns_it_down() {
        for (camera, roll) in [CameraIntrinsics::NYU, CameraIntrinsics::NYU.y_up(), CameraIntrinsics::MSRA]
            .into_iter()
            .flat_map(|c| [(c, CropRoll::ArmDown), (c, CropRoll::ArmDownWidest)])
        {
            let estimate = roll.arm_estimate().expect("a turn");
            for deg in [-170.0f64, -90.0, -30.0, 0.0, 45.0, 90.0, 135.0, 180.0] {
                let centre = [30.0, -20.0, 600.0];
                let img = frame(&camera, centre, deg.to_radians(), true);
                let spec = CropSpec { cube_mm: 300.0, size: 96 };
                let mut crop = Crop::new(&img, CropTransform::new(camera, centre, spec).unwrap());
                let arm = arm_direction(&crop, estimate).expect("an arm");
                let off = (arm - deg.to_radians()).sin().abs();
                assert!(off < 0.1, "{deg}: arm at {:.1} deg", arm.to_degrees());
                turn(&mut crop, roll);
                let down = arm_direction(&crop, estimate).expect("an arm after the turn");
                assert!((down - std::f64::consts::FRAC_PI_2).abs() < 0.1, "{deg}: {:.1}", down.to_degrees());
            }
        }
    }

    /// A further turn lands the arm that much past +v, in one resampling, on cameras whose v
    /// axis points down or up alike; a crop as seen is turned by the further turn alone.
    #[test]
    fn a_further_turn_lands_the_arm_past_the_bottom_by_that_angle() {
        for camera in [CameraIntrinsics::NYU, CameraIntrinsics::NYU.y_up()] {
            for (deg, extra_deg) in [(-120.0f64, 20.0f64), (30.0, -20.0), (170.0, 10.0), (60.0, 0.0)] {
                let centre = [10.0, 25.0, 620.0];
                let img = frame(&camera, centre, deg.to_radians(), true);
                let spec = CropSpec { cube_mm: 300.0, size: 96 };
                let seen = Crop::new(&img, CropTransform::new(camera, centre, spec).unwrap());
                let (mut plain, mut further) = (seen.clone(), seen.clone());
                let base = turn(&mut plain, CropRoll::ArmDown);
                let applied = turn_by(&mut further, CropRoll::ArmDown, extra_deg.to_radians());
                assert!((applied - base - extra_deg.to_radians()).abs() < 1e-9, "{deg}: {applied} vs {base}");
                // The arm found once and the roll apart: the same view, to the bit.
                let mut apart = seen.clone();
                let once = arm_turn(&seen, CropRoll::ArmDown);
                assert_eq!(roll_by(&mut apart, once, extra_deg.to_radians()), applied);
                assert_eq!((apart.depth(), apart.transform()), (further.depth(), further.transform()));
                let arm = arm_direction(&further, ArmEstimate::AllCrossings).expect("an arm").to_degrees();
                let want = 90.0 + extra_deg;
                assert!((arm - want).abs() < 6.0, "{deg} + {extra_deg}: the arm at {arm:.1} deg, not {want}");
                let mut as_seen = seen.clone();
                let alone = turn_by(&mut as_seen, CropRoll::AsSeen, extra_deg.to_radians());
                assert_eq!(alone, extra_deg.to_radians());
                let arm = arm_direction(&as_seen, ArmEstimate::AllCrossings).expect("an arm").to_degrees();
                let want = deg + extra_deg;
                assert!(
                    ((arm - want + 180.0).rem_euclid(360.0) - 180.0).abs() < 6.0,
                    "as seen {deg} + {extra_deg}: {arm:.1}"
                );
            }
        }
    }

    /// A finger that reaches the ring pulls the mean of every crossing towards it; the widest
    /// crossing is the arm's, however the hand is turned.
    #[test]
    fn the_widest_crossing_is_the_arm_not_a_finger_reaching_the_ring() {
        let camera = CameraIntrinsics::NYU;
        let centre = [20.0, 10.0, 650.0];
        let [mu, mv, _] = camera.xyz_to_uvd(centre);
        let px_per_mm = camera.fx / centre[2];
        for deg in [-150.0f64, -60.0, 0.0, 75.0, 160.0] {
            let (arm, finger) = (deg.to_radians(), (deg + 110.0).to_radians());
            let mut img = DepthImage::zeros(640, 480);
            for v in 0..480 {
                for u in 0..640 {
                    let (x, y) = ((u as f64 - mu) / px_per_mm, (v as f64 - mv) / px_per_mm);
                    let strip = |a: f64, half_width: f64, length: f64| {
                        let along = x * a.cos() + y * a.sin();
                        along > 0.0 && along < length && (-x * a.sin() + y * a.cos()).abs() < half_width
                    };
                    // A palm, an arm 60 mm across and a finger 18 mm across to 140 mm.
                    if x.hypot(y) < 45.0 || strip(arm, 30.0, 1000.0) || strip(finger, 9.0, 140.0) {
                        img.pixels_mut()[v * 640 + u] = centre[2] as f32;
                    }
                }
            }
            let spec = CropSpec { cube_mm: 300.0, size: 96 };
            let crop = Crop::new(&img, CropTransform::new(camera, centre, spec).unwrap());
            let off = |e| (arm_direction(&crop, e).expect("an arm") - arm).sin().asin().abs().to_degrees();
            let (all, widest) = (off(ArmEstimate::AllCrossings), off(ArmEstimate::WidestCrossing));
            assert!(widest < 2.0 && all > 8.0, "{deg}: all crossings {all:.1} deg off, widest {widest:.1}");
        }
    }

    #[test]
    fn a_blob_without_an_arm_stays_as_seen() {
        let camera = CameraIntrinsics::NYU;
        let mut img = DepthImage::zeros(640, 480);
        let centre = [0.0, 0.0, 600.0];
        let [mu, mv, _] = camera.xyz_to_uvd(centre);
        for v in 0..480 {
            for u in 0..640 {
                if ((u as f64 - mu).powi(2) + (v as f64 - mv).powi(2)).sqrt() < 40.0 {
                    img.pixels_mut()[v * 640 + u] = 600.0;
                }
            }
        }
        let spec = CropSpec { cube_mm: 300.0, size: 96 };
        let mut crop = Crop::new(&img, CropTransform::new(camera, centre, spec).unwrap());
        let before = crop.clone();
        for estimate in [ArmEstimate::AllCrossings, ArmEstimate::WidestCrossing] {
            assert_eq!(arm_direction(&crop, estimate), None);
        }
        assert_eq!(turn(&mut crop, CropRoll::ArmDown), 0.0);
        assert_eq!(turn(&mut crop, CropRoll::ArmDownWidest), 0.0);
        assert_eq!(crop, before);
        assert_eq!(turn(&mut crop, CropRoll::AsSeen), 0.0);
    }

    #[test]
    fn a_turned_crop_is_the_rolled_crop_of_the_frame_and_maps_points_back() {
        let camera = CameraIntrinsics::NYU.y_up();
        let centre = [-60.0, 40.0, 700.0];
        let img = frame(&camera, centre, 2.5, false);
        let spec = CropSpec { cube_mm: 300.0, size: 128 };
        let t = CropTransform::new(camera, centre, spec).unwrap();
        let mut turned = Crop::new(&img, t);
        turn(&mut turned, CropRoll::ArmDown);
        let roll = turned.transform().roll();
        assert!(roll.abs() > 0.5);
        let direct = Crop::new(&img, t.rolled(roll));
        // Inside the inscribed circle both read the same rays (up to nearest-pixel rounding).
        let (mut same, mut inside) = (0, 0);
        for j in 0..128 {
            for i in 0..128 {
                if ((i as f64 - 63.5).powi(2) + (j as f64 - 63.5).powi(2)).sqrt() < 60.0 {
                    inside += 1;
                    let p = j * 128 + i;
                    let agree = turned.hand_mask()[p] == direct.hand_mask()[p]
                        && (turned.depth()[p] - direct.depth()[p]).abs() < 2.0;
                    same += agree as usize;
                }
            }
        }
        assert!(same as f64 > 0.97 * inside as f64, "{same} of {inside}");
        // Camera points go through the rolled transform and back exactly, and the centre stays.
        let rt = *turned.transform();
        for p in [[-10.0, 70.0, 690.0], [-120.0, 10.0, 760.0], centre] {
            let back = rt.inverse(rt.forward(p));
            assert!((0..3).all(|k| (back[k] - p[k]).abs() < 1e-9), "{back:?}");
            let c = rt.from_crop_camera(rt.to_crop_camera(p));
            assert!((0..3).all(|k| (c[k] - p[k]).abs() < 1e-9));
        }
        let c = rt.forward(centre);
        assert!((c[0] - 64.0).abs() < 1e-9 && (c[1] - 64.0).abs() < 1e-9 && c[2].abs() < 1e-9);
        let m = rt.to_crop_camera(centre);
        assert!((0..3).all(|k| (m[k] - centre[k]).abs() < 1e-9));
    }
}
