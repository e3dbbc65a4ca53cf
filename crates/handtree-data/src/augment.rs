//! Data augmentation of hand crops (paper, "Data augmentation"): the standard rigid set (random
//! scale and in-plane rotation) and the paper's non-rigid one: the hand's kinematic parameters
//! are deformed (palm stretched along the hand's x or y axis or both, fingers' lengths scaled, joint
//! angles perturbed, then an in-plane rotation), and the depth is warped to match by a 3D
//! thin-plate spline from the old joints to the new ones, plus auxiliary points that keep the
//! forearm in place and the thumb's base from extrapolating. The warped point cloud is
//! re-projected with a z-buffer and small holes are closed. Joints and crop stay consistent.

use std::cell::RefCell;

use handtree_core::kinematics::{HandFrame, Kinematics};
use handtree_core::{Crop, Finger, HandLayout, Points, Rng, ThinPlateSpline, cone_background};
use nalgebra::{Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// Which augmentation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum AugmentMode {
    /// None.
    #[default]
    Off,
    /// Random scale and in-plane rotation (the paper's set for MSRA).
    Standard,
    /// The paper's non-rigid deformation and in-plane rotation (its NYU set).
    NonRigid,
}

/// How the non-rigid augmentation stretches the palm (paper section 4.3: "palm can be stretched
/// in the direction of x or y. We stretch each direction by a random factor").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PalmStretch {
    /// Along one of the hand's x and y axes, chosen at random, by one factor (the first
    /// sentence's reading; runs from before the setting).
    #[default]
    OneAxis,
    /// Along both axes, each by its own factor (the second sentence's reading).
    EachAxis,
}

/// Parameters of the augmentation (ranges are uniform).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AugmentConfig {
    /// Which augmentation.
    pub mode: AugmentMode,
    /// In-plane rotation range (degrees, ±): the paper's two sets use 30 and 90.
    pub rotation_deg: f64,
    /// Non-rigid: palm stretch factor range (see `palm_stretch` for the axes).
    pub palm_scale: [f64; 2],
    /// Non-rigid: which of the hand's axes the palm is stretched along.
    pub palm_stretch: PalmStretch,
    /// Non-rigid: finger length factor range (per finger).
    pub finger_scale: [f64; 2],
    /// Non-rigid: joint angle perturbation (degrees, ±, flexion and abduction per bone).
    pub angle_deg: f64,
    /// Standard: hand scale range.
    pub scale: [f64; 2],
    /// Seed of the augmentation's randomness (each sample draws from (seed, its index)).
    pub seed: u64,
    /// Non-rigid: the three auxiliary points at the thumb's base stay where they are, as the
    /// paper's "three fixed points"; false (the default, and runs from before the setting):
    /// they move with the palm's stretch.
    pub fixed_thumb_points: bool,
}

impl Default for AugmentConfig {
    /// Off; when switched on, the paper's parameters (its second NYU set: rotation ±90).
    fn default() -> Self {
        Self {
            mode: AugmentMode::Off,
            rotation_deg: 90.0,
            palm_scale: [0.85, 1.05],
            palm_stretch: PalmStretch::OneAxis,
            finger_scale: [0.85, 1.05],
            angle_deg: 7.5,
            scale: [0.9, 1.05],
            seed: 0xA06,
            fixed_thumb_points: false,
        }
    }
}

/// Buffers of the warp, kept per thread so that augmenting allocates nothing after warm-up.
#[derive(Default)]
struct Scratch {
    src: Points,
    dst: Points,
    zbuf: Vec<f32>,
    filled: Vec<f32>,
    mark: Vec<u8>,
    queue: Vec<usize>,
    component: Vec<usize>,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

/// What one augmentation did (for tests and pictures).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Deformation {
    /// Palm stretch factors along the hand's x and y axes (1.0: not stretched).
    pub palm: [f64; 2],
    /// Finger length factors (thumb, index, middle, ring, pinky).
    pub fingers: [f64; 5],
    /// In-plane rotation (radians).
    pub rotation: f64,
    /// Overall scale.
    pub scale: f64,
}

/// Auxiliary control points (paper Fig. 6): around the wrist and along the forearm (fixed in
/// the camera: the arm does not move), and at the base of the thumb (moving with the palm
/// unless `fixed_thumb`, so the spline does not extrapolate there). Returns (sources, targets)
/// in camera mm.
fn auxiliary(frame: &HandFrame, palm: [f64; 2], fixed_thumb: bool) -> ([[f64; 3]; 8], [[f64; 3]; 8]) {
    let fixed =
        [[-25.0, -5.0, 0.0], [25.0, -5.0, 0.0], [0.0, -45.0, 0.0], [-22.0, -45.0, 0.0], [22.0, -45.0, 0.0]];
    let thumb_base = [[16.0, 14.0, 12.0], [16.0, 14.0, -12.0], [30.0, 10.0, 0.0]];
    let mut src = [[0.0; 3]; 8];
    let mut dst = [[0.0; 3]; 8];
    let put = |p: Vector3<f64>| [p.x, p.y, p.z];
    for (i, p) in fixed.iter().chain(&thumb_base).enumerate() {
        let h = Vector3::new(p[0], p[1], p[2]);
        src[i] = put(frame.to_camera(h));
        let mut moved = h;
        if i >= fixed.len() && !fixed_thumb {
            moved.x *= palm[0];
            moved.y *= palm[1];
        }
        dst[i] = put(frame.to_camera(moved));
    }
    (src, dst)
}

/// The in-plane rotation: by `angle` about the line of sight through `centre` (the ray from
/// the camera to the crop centre, so the view onto the hand is unchanged and nothing hidden is
/// uncovered), then a scaling by `scale` about `centre`.
fn in_plane_rotation(centre: Vector3<f64>, angle: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(centre), angle)
}

/// The joints moved in place as [`warp`] moves the crop's points by the in-plane part.
fn in_plane_joints(joints: &mut [[f64; 3]], centre: Vector3<f64>, angle: f64, scale: f64) {
    let r = in_plane_rotation(centre, angle);
    for p in joints {
        let q = centre + r * (Vector3::from(*p) - centre) * scale;
        *p = [q.x, q.y, q.z];
    }
}

/// Augments one sample in place: its crop (`crop`'s transform is kept: the same centre and
/// cube) and its labels `joints` in `layout` (camera mm). Randomness from `rng`. Returns what
/// was done. The non-rigid deformation needs the canonical hand's kinematic tree: layouts that
/// label all of it (canonical, NYU 36, MSRA 21) get it, the other joints of the layout follow
/// the spline; layouts that do not (NYU 14, ICVL 16) get the in-plane rotation only.
pub fn augment(
    config: &AugmentConfig,
    crop: &mut Crop,
    layout: &HandLayout,
    joints: &mut [[f64; 3]],
    rng: &mut Rng,
) -> Deformation {
    let rotation = rng.uniform(-config.rotation_deg, config.rotation_deg).to_radians();
    let mut d = Deformation { palm: [1.0; 2], fingers: [1.0; 5], rotation, scale: 1.0 };
    let centre = Vector3::from(crop.transform().centre());
    match config.mode {
        AugmentMode::Off => return d,
        AugmentMode::Standard => {
            d.scale = rng.uniform(config.scale[0], config.scale[1]);
            warp(crop, None, centre, d.rotation, d.scale);
            in_plane_joints(joints, centre, d.rotation, d.scale);
        }
        AugmentMode::NonRigid => {
            let rigid_only = |crop: &mut Crop, joints: &mut [[f64; 3]], d: &mut Deformation| {
                d.palm = [1.0; 2];
                d.fingers = [1.0; 5];
                warp(crop, None, centre, d.rotation, 1.0);
                in_plane_joints(joints, centre, d.rotation, 1.0);
            };
            let Some(hand) = layout.canonical_hand(joints) else {
                rigid_only(crop, joints, &mut d);
                return d;
            };
            let mut kin = Kinematics::of(&hand);
            let factor = |rng: &mut Rng| rng.uniform(config.palm_scale[0], config.palm_scale[1]);
            match config.palm_stretch {
                PalmStretch::OneAxis => {
                    let axis = rng.below(2);
                    d.palm[axis] = factor(rng);
                }
                PalmStretch::EachAxis => d.palm = [factor(rng), factor(rng)],
            }
            for (axis, &f) in d.palm.iter().enumerate() {
                kin.stretch_palm(axis, f);
            }
            for f in Finger::ALL {
                d.fingers[f as usize] = rng.uniform(config.finger_scale[0], config.finger_scale[1]);
                kin.scale_finger(f, d.fingers[f as usize]);
                for bone in 0..3 {
                    let a = config.angle_deg.to_radians();
                    kin.bend(f, bone, rng.uniform(-a, a), rng.uniform(-a, a));
                }
            }
            let moved = kin.joints();
            let (aux_src, aux_dst) = auxiliary(&kin.frame, d.palm, config.fixed_thumb_points);
            let src: Vec<[f64; 3]> = hand.iter().chain(&aux_src).copied().collect();
            let dst: Vec<[f64; 3]> = moved.iter().chain(&aux_dst).copied().collect();
            let Ok(tps) = ThinPlateSpline::fit(&src, &dst) else {
                // A degenerate hand (e.g. collapsed labels): keep only the rigid part.
                rigid_only(crop, joints, &mut d);
                return d;
            };
            warp(crop, Some(&tps), centre, d.rotation, 1.0);
            // The canonical joints move exactly as the kinematics say; the layout's others
            // (NYU's extra knuckle and palm points) as the spline moves the depth around them.
            for (j, p) in joints.iter_mut().enumerate() {
                *p = match layout.canonical.iter().position(|&c| c == Some(j)) {
                    Some(c) => moved[c],
                    None => tps.map(*p),
                };
            }
            in_plane_joints(joints, centre, d.rotation, 1.0);
        }
    }
    d
}

/// Warps the crop's hand points (TPS, then in-plane rotation and scale about the centre),
/// re-projects them with a z-buffer and closes small holes.
fn warp(crop: &mut Crop, tps: Option<&ThinPlateSpline>, centre: Vector3<f64>, angle: f64, scale: f64) {
    SCRATCH.with(|s| {
        let s = &mut *s.borrow_mut();
        let t = *crop.transform();
        let size = crop.size();
        s.src.clear();
        for (p, (&z, &h)) in crop.depth().iter().zip(crop.hand_mask()).enumerate() {
            if h {
                let q = t.inverse([(p % size) as f64, (p / size) as f64, z as f64]);
                s.src.push([q[0] as f32, q[1] as f32, q[2] as f32]);
            }
        }
        match tps {
            Some(tps) => tps.map_into(&s.src, &mut s.dst),
            None => s.dst.clone_from(&s.src),
        }
        let r = in_plane_rotation(centre, angle).matrix().map(|x| x as f32);
        let (cx, cy, cz) = (centre.x as f32, centre.y as f32, centre.z as f32);
        let sc = scale as f32;
        let mz = t.centre()[2] as f32;
        let half = (t.spec().cube_mm / 2.0) as f32;
        s.zbuf.clear();
        s.zbuf.resize(size * size, f32::INFINITY);
        for i in 0..s.dst.len() {
            let (x, y, z) = (s.dst.x[i] - cx, s.dst.y[i] - cy, s.dst.z[i] - cz);
            let q = [
                r[(0, 0)] * x + r[(0, 1)] * y + r[(0, 2)] * z,
                r[(1, 0)] * x + r[(1, 1)] * y + r[(1, 2)] * z,
                r[(2, 0)] * x + r[(2, 1)] * y + r[(2, 2)] * z,
            ];
            let p = [(cx + sc * q[0]) as f64, (cy + sc * q[1]) as f64, (cz + sc * q[2]) as f64];
            let c = t.forward(p);
            let (u, v) = (c[0].round(), c[1].round());
            if u < 0.0 || v < 0.0 || u >= size as f64 || v >= size as f64 {
                continue;
            }
            let k = v as usize * size + u as usize;
            let zc = p[2] as f32 - mz;
            if zc.abs() <= half && zc < s.zbuf[k] {
                s.zbuf[k] = zc;
            }
        }
        close_cracks(&mut s.zbuf, &mut s.filled, size);
        fill_enclosed_holes(&mut s.zbuf, &mut s.mark, &mut s.queue, &mut s.component, size);
        for (k, d) in crop.depth_mut().iter_mut().enumerate() {
            let z = s.zbuf[k];
            *d = if z.is_finite() { z } else { cone_background((k % size) as f64, (k / size) as f64, size) };
        }
        for (m, z) in crop.hand_mask_mut().iter_mut().zip(&s.zbuf) {
            *m = z.is_finite();
        }
    });
}

/// Fills empty pixels (infinite depth) that have at least 4 of their 8 neighbours filled with
/// the nearest of those neighbours' depths: splatting gaps and stretch cracks close (including
/// at fingertips), a straight silhouette does not grow. Two passes.
fn close_cracks(zbuf: &mut [f32], out: &mut Vec<f32>, size: usize) {
    for _ in 0..2 {
        out.clear();
        out.extend_from_slice(zbuf);
        for v in 1..size.saturating_sub(1) {
            for u in 1..size - 1 {
                let k = v * size + u;
                if zbuf[k].is_finite() {
                    continue;
                }
                let (mut n, mut near) = (0, f32::INFINITY);
                for (du, dv) in [(-1i64, -1i64), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)] {
                    let z = zbuf[(v as i64 + dv) as usize * size + (u as i64 + du) as usize];
                    if z.is_finite() {
                        n += 1;
                        near = near.min(z);
                    }
                }
                if n >= 4 {
                    out[k] = near;
                }
            }
        }
        zbuf.copy_from_slice(out);
    }
}

/// Fills small empty regions enclosed by the hand, up to 1 % of the crop (larger ones, like the
/// loop of a pinch, are real background), from their rim inwards: cracks of a few pixels with
/// the nearer neighbouring depth (they belong to the surface in front), larger gaps, surface
/// uncovered where a finger moved, with the farther one (what was hidden lies behind).
fn fill_enclosed_holes(
    zbuf: &mut [f32],
    mark: &mut Vec<u8>,
    queue: &mut Vec<usize>,
    component: &mut Vec<usize>,
    size: usize,
) {
    const OUTSIDE: u8 = 1;
    const SEEN: u8 = 2;
    let max_hole = size * size / 100;
    mark.clear();
    mark.resize(size * size, 0);
    let neighbours = |k: usize| {
        let (u, v) = (k % size, k / size);
        [
            (u > 0).then(|| k - 1),
            (u + 1 < size).then_some(k + 1),
            (v > 0).then(|| k - size),
            (v + 1 < size).then_some(k + size),
        ]
    };
    // Background reachable from the border is outside.
    queue.clear();
    for k in 0..size * size {
        let (u, v) = (k % size, k / size);
        if (u == 0 || v == 0 || u == size - 1 || v == size - 1) && !zbuf[k].is_finite() {
            mark[k] = OUTSIDE;
            queue.push(k);
        }
    }
    while let Some(k) = queue.pop() {
        for n in neighbours(k).into_iter().flatten() {
            if mark[n] == 0 && !zbuf[n].is_finite() {
                mark[n] = OUTSIDE;
                queue.push(n);
            }
        }
    }
    for start in 0..size * size {
        if mark[start] != 0 || zbuf[start].is_finite() {
            continue;
        }
        // One enclosed component.
        component.clear();
        mark[start] = SEEN;
        queue.push(start);
        while let Some(k) = queue.pop() {
            component.push(k);
            for n in neighbours(k).into_iter().flatten() {
                if mark[n] == 0 && !zbuf[n].is_finite() {
                    mark[n] = SEEN;
                    queue.push(n);
                }
            }
        }
        if component.len() > max_hole {
            continue;
        }
        // Rim inwards: each pass fills the pixels touching filled ones.
        let crack = component.len() <= 6;
        let mut left = component.len();
        while left > 0 {
            let before = left;
            for &k in component.iter() {
                if zbuf[k].is_finite() {
                    continue;
                }
                let filled = neighbours(k).into_iter().flatten().map(|n| zbuf[n]).filter(|z| z.is_finite());
                let pick = if crack {
                    filled.fold(f32::INFINITY, f32::min)
                } else {
                    filled.fold(f32::NEG_INFINITY, f32::max)
                };
                if pick.is_finite() {
                    zbuf[k] = pick;
                    left -= 1;
                }
            }
            if left == before {
                break;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::render::SensorEffects;
    use crate::synth::{SynthConfig, Synthesizer};
    use handtree_core::{CropSpec, CropTransform, JointLayout, Joints, Skeleton, palm_centre};

    fn canonical() -> &'static HandLayout {
        JointLayout::Canonical21.hand()
    }

    fn sample(i: u64, sensor: SensorEffects) -> (Crop, Joints, Vec<bool>) {
        let mut s = Synthesizer::new(SynthConfig { sensor, ..SynthConfig::default() });
        let g = s.generate(21, i);
        let t = CropTransform::new(s.config().camera, palm_centre(&g.joints), CropSpec::default()).unwrap();
        (Crop::new(s.depth(), t), g.joints, g.visible.to_vec())
    }

    /// The forearm's points never move; the thumb's three move with the palm's stretch unless
    /// `fixed_thumb_points` (the paper's "fixed points").
    #[test]
    fn thumb_points_follow_the_palm_unless_fixed() {
        let frame =
            HandFrame { origin: Vector3::new(10.0, -20.0, 600.0), axes: nalgebra::Matrix3::identity() };
        let stretch = [1.2, 1.0];
        let (src, moving) = auxiliary(&frame, stretch, false);
        let (src_fixed, fixed) = auxiliary(&frame, stretch, true);
        assert_eq!(src, src_fixed);
        assert_eq!(&moving[..5], &src[..5], "forearm points stay");
        assert_eq!(fixed, src, "every point stays when the thumb's are fixed");
        for i in 5..8 {
            // Hand x is scaled by 1.2 about the wrist: 16 mm -> 19.2 mm, 30 -> 36.
            let dx = moving[i][0] - src[i][0];
            assert!((dx - 0.2 * (src[i][0] - 10.0)).abs() < 1e-9, "point {i}: {dx}");
        }
    }

    /// One axis: one factor drawn, the other 1; each axis: both drawn. The joints are the
    /// kinematics' with the palm stretched by exactly the factors reported.
    #[test]
    fn the_palm_is_stretched_along_the_axes_drawn() {
        for stretch in [PalmStretch::OneAxis, PalmStretch::EachAxis] {
            let config = AugmentConfig {
                mode: AugmentMode::NonRigid,
                palm_stretch: stretch,
                rotation_deg: 0.0,
                angle_deg: 0.0,
                finger_scale: [1.0, 1.0],
                ..AugmentConfig::default()
            };
            let mut rigid = 0;
            for i in 0..10 {
                let (mut crop, mut joints, _) = sample(i, SensorEffects::NONE);
                let mut kin = Kinematics::of(&joints);
                let d = augment(&config, &mut crop, canonical(), &mut joints, &mut Rng::stream(3, i));
                if d.palm == [1.0; 2] {
                    // A hand whose spline system is singular keeps the rigid part only.
                    rigid += 1;
                    continue;
                }
                let drawn = d.palm.iter().filter(|&&f| f != 1.0).count();
                assert_eq!(
                    drawn,
                    if stretch == PalmStretch::OneAxis { 1 } else { 2 },
                    "{stretch:?} {i}: {d:?}"
                );
                assert!(d.palm.iter().all(|f| (0.85..=1.05).contains(f)), "{d:?}");
                kin.stretch_palm(0, d.palm[0]);
                kin.stretch_palm(1, d.palm[1]);
                for (a, b) in joints.iter().zip(kin.joints()) {
                    for k in 0..3 {
                        assert!((a[k] - b[k]).abs() < 1e-9, "{stretch:?} {i}: {a:?} vs {b:?}");
                    }
                }
            }
            assert!(rigid <= 1, "{stretch:?}: {rigid} of 10 hands kept rigid");
        }
    }

    #[test]
    fn off_changes_nothing() {
        let (mut crop, mut joints, _) = sample(0, SensorEffects::default());
        let before = (crop.clone(), joints);
        augment(&AugmentConfig::default(), &mut crop, canonical(), &mut joints, &mut Rng::new(1));
        assert_eq!((crop, joints), before);
    }

    #[test]
    fn non_rigid_scales_fingers_as_drawn_and_keeps_the_forearm() {
        let config = AugmentConfig { mode: AugmentMode::NonRigid, ..AugmentConfig::default() };
        for i in 0..20 {
            let (mut crop, mut joints, _) = sample(i, SensorEffects::NONE);
            let before = joints;
            let d = augment(&config, &mut crop, canonical(), &mut joints, &mut Rng::stream(2, i));
            let len = |j: &Joints, a: usize, b: usize| {
                ((j[a][0] - j[b][0]).powi(2) + (j[a][1] - j[b][1]).powi(2) + (j[a][2] - j[b][2]).powi(2))
                    .sqrt()
            };
            for (a, b) in Skeleton::bones().filter(|&(a, _)| a != Skeleton::WRIST) {
                let f = Skeleton::finger_of(b).unwrap() as usize;
                let ratio = len(&joints, a, b) / len(&before, a, b);
                assert!(
                    (ratio - d.fingers[f]).abs() < 1e-6,
                    "sample {i} bone {a}-{b}: {ratio} vs {}",
                    d.fingers[f]
                );
            }
            // The wrist only turns with the in-plane rotation about the centre.
            let c = crop.transform().centre();
            let r =
                |p: [f64; 3]| ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt();
            assert!((r(joints[0]) - r(before[0])).abs() < 1e-6);
            assert!(crop.hand_mask().iter().filter(|m| **m).count() > 500, "the hand survived the warp");
        }
    }

    /// The appearance condition holds after augmentation: at the pixel of a joint the renderer
    /// saw, the warped surface lies in front of the joint (within 1 mm), for at least 99 % of
    /// them (the rest: fingertips at the silhouette, where resampling lands on background).
    #[test]
    fn augmented_joints_stay_behind_the_surface() {
        for mode in [AugmentMode::Off, AugmentMode::Standard, AugmentMode::NonRigid] {
            let config = AugmentConfig { mode, ..AugmentConfig::default() };
            let (mut checked, mut failed) = (0, 0);
            for i in 0..40 {
                let (mut crop, mut joints, visible) = sample(i, SensorEffects::NONE);
                augment(&config, &mut crop, canonical(), &mut joints, &mut Rng::stream(3, i));
                let t = *crop.transform();
                for (j, p) in joints.iter().enumerate() {
                    if !visible[j] {
                        continue;
                    }
                    let c = t.forward(*p);
                    let Some(k) = crop.pixel_at(c[0], c[1]) else { continue };
                    checked += 1;
                    let ok = crop.hand_mask()[k] && (crop.depth()[k] as f64) < c[2] + 1.0;
                    failed += usize::from(!ok);
                }
            }
            println!("{mode:?}: {failed} of {checked} visible joints behind the surface");
            assert!(checked > 300, "{mode:?}: {checked}");
            assert!(
                failed * 100 <= checked,
                "{mode:?}: {failed} of {checked} visible joints behind the surface"
            );
        }
    }

    /// A layout with more joints than the canonical hand: its canonical joints move exactly as
    /// in the canonical layout, its others by the same spline (a point midway along a bone stays
    /// near the middle of the moved bone); a layout without the kinematic tree is turned only.
    #[test]
    fn other_layouts_follow_the_same_deformation() {
        let config = AugmentConfig { mode: AugmentMode::NonRigid, ..AugmentConfig::default() };
        let nyu = JointLayout::Nyu36.hand();
        for i in 0..5 {
            let (crop0, hand, _) = sample(i, SensorEffects::NONE);
            // An NYU-36 labelling of the canonical hand: canonical joints where NYU has them,
            // the extra points midway along the bones.
            let mut labels = vec![[0.0; 3]; 36];
            for (c, j) in nyu.canonical.iter().enumerate() {
                labels[j.unwrap()] = hand[c];
            }
            for f in nyu.fingers {
                for k in [1, 3] {
                    labels[f[k]] = std::array::from_fn(|a| 0.5 * (labels[f[k - 1]][a] + labels[f[k + 1]][a]));
                }
            }
            for p in [30, 31, 32, 33, 34] {
                labels[p] = std::array::from_fn(|a| 0.5 * (hand[0][a] + hand[9][a]) + p as f64 - 32.0);
            }
            let (mut c1, mut j1) = (crop0.clone(), hand);
            augment(&config, &mut c1, canonical(), &mut j1, &mut Rng::stream(4, i));
            let (mut c2, mut j2) = (crop0.clone(), labels.clone());
            augment(&config, &mut c2, nyu, &mut j2, &mut Rng::stream(4, i));
            assert_eq!(c1, c2, "the same depth warp");
            for (c, j) in nyu.canonical.iter().enumerate() {
                assert_eq!(j2[j.unwrap()], j1[c]);
            }
            for f in nyu.fingers {
                let mid: [f64; 3] = std::array::from_fn(|a| 0.5 * (j2[f[2]][a] + j2[f[4]][a]));
                let dist =
                    |p: &[f64; 3], q: &[f64; 3]| (0..3).map(|a| (p[a] - q[a]).powi(2)).sum::<f64>().sqrt();
                let (d, bone) = (dist(&mid, &j2[f[3]]), dist(&j2[f[2]], &j2[f[4]]));
                assert!(
                    d < 0.15 * bone,
                    "sample {i}: a mid-bone point {d:.2} mm off the moved {bone:.1} mm bone"
                );
            }
            let mut j3: Vec<[f64; 3]> = labels.iter().take(14).copied().collect();
            let before = j3.clone();
            let (mut c3, nyu14) = (crop0.clone(), JointLayout::Nyu14.hand());
            let d = augment(&config, &mut c3, nyu14, &mut j3, &mut Rng::stream(4, i));
            assert_eq!((d.palm, d.fingers), ([1.0; 2], [1.0; 5]), "rigid only");
            let centre = Vector3::from(c3.transform().centre());
            for (a, b) in before.iter().zip(&j3) {
                let r = |p: &[f64; 3]| (Vector3::from(*p) - centre).norm();
                assert!((r(a) - r(b)).abs() < 1e-9, "a rotation about the centre");
            }
        }
    }
}
