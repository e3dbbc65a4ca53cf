//! The renderer's hand fitted to labelled joints (inverse kinematics), and how much the render
//! of the fit looks like the real frame: the realism measure of the synthetic hands.
//!
//! The fit moves the hand model (rotation, position, palm and finger scale, the 21 joint
//! angles within their limits, either chirality) so that its joints meet the labels, by
//! Levenberg-Marquardt on numeric derivatives. The comparison renders the fitted hand with its
//! forearm through a sensor model and compares it with the real frame inside the 300 mm cube
//! around the labelled palm: the silhouette IoU and the median depth residual where both see
//! the hand.
//!
//! Frames here are the renderer's: camera mm, x right, y down, z forward.

use handtree_core::{CameraIntrinsics, DepthImage, JOINT_COUNT, Rng};
use nalgebra::{DMatrix, DVector, Matrix3, Rotation3, Vector3};

use super::HandSurface;
use super::hand_model::{self, DOF, HandPose, HandShape, LIMITS};
use super::pose_sampler::WristRange;
use super::render::{Renderer, SensorEffects};
use super::sensor::SensorModel;

/// A fitted hand: its shape, pose and placement (camera from hand frame), and how well it
/// meets the labels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FittedHand {
    /// Palm and finger scales (thickness 1, wrist straight).
    pub shape: HandShape,
    /// Joint angles, within the limits.
    pub pose: HandPose,
    /// Camera from hand frame (a mirror included for a left hand).
    pub rotation: Matrix3<f64>,
    /// The wrist (hand-frame origin) in the camera frame (mm).
    pub translation: Vector3<f64>,
    /// A left hand (the model mirrored).
    pub left: bool,
    /// Root mean square distance of the fitted joints from the labels (mm).
    pub rms_mm: f64,
}

/// Labelled joints for the fit: canonical joints (camera mm, y down) where known, and, where
/// the labels have them, the direction across the wrist towards the thumb (NYU's radial minus
/// ulnar wrist point), which fixes the turn about the forearm.
#[derive(Debug, Clone, PartialEq)]
pub struct FitTargets {
    /// Per canonical joint, its labelled position.
    pub joints: [Option<Vector3<f64>>; JOINT_COUNT],
    /// Unit direction towards the thumb side across the wrist.
    pub thumb_side: Option<Vector3<f64>>,
}

/// Parameters: rotation vector (3), wrist (3), palm and finger scale (2), joint angles (21).
const PARAMS: usize = 8 + DOF;
/// Weight of the thumb-side direction, in mm per unit of direction error.
const SIDE_WEIGHT: f64 = 40.0;

fn unpack(p: &DVector<f64>, left: bool) -> (Matrix3<f64>, Vector3<f64>, HandShape, HandPose) {
    let r = *Rotation3::new(Vector3::new(p[0], p[1], p[2])).matrix();
    let mirror = hand_model::mirror(left);
    let shape = HandShape { palm: p[6], fingers: [p[7]; 5], ..HandShape::default() };
    let pose = HandPose { angles: std::array::from_fn(|i| p[8 + i]) };
    (r * mirror, Vector3::new(p[3], p[4], p[5]), shape, pose)
}

/// Keeps the scales in 0.7-1.3 and the angles within their limits.
fn clamp(p: &mut DVector<f64>) {
    p[6] = p[6].clamp(0.7, 1.3);
    p[7] = p[7].clamp(0.7, 1.3);
    for (i, l) in LIMITS.iter().enumerate() {
        p[8 + i] = p[8 + i].clamp(l.min_deg.to_radians(), l.max_deg.to_radians());
    }
}

fn residuals(p: &DVector<f64>, left: bool, t: &FitTargets) -> DVector<f64> {
    let (r, origin, shape, pose) = unpack(p, left);
    let joints = hand_model::joints(&shape, &pose);
    let mut out = Vec::with_capacity(3 * JOINT_COUNT + 3);
    for (j, target) in t.joints.iter().enumerate() {
        if let Some(target) = target {
            let q = r * joints[j] + origin;
            out.extend((q - target).iter());
        }
    }
    if let Some(side) = t.thumb_side {
        let x = r * Vector3::x();
        out.extend(((x - side) * SIDE_WEIGHT).iter());
    }
    DVector::from_vec(out)
}

/// Fits the hand of one chirality from `init` by Levenberg-Marquardt (numeric Jacobian).
fn fit_one(t: &FitTargets, left: bool, init: DVector<f64>) -> (DVector<f64>, f64) {
    let mut p = init;
    clamp(&mut p);
    let mut res = residuals(&p, left, t);
    let mut cost = res.norm_squared();
    let mut lambda = 1e-2;
    for _ in 0..200 {
        let mut jac = DMatrix::zeros(res.len(), PARAMS);
        for k in 0..PARAMS {
            let step = if !(3..6).contains(&k) { 1e-5 } else { 1e-3 };
            let mut q = p.clone();
            q[k] += step;
            let dr = (residuals(&q, left, t) - &res) / step;
            jac.set_column(k, &dr);
        }
        let jt = jac.transpose();
        let jtj = &jt * &jac;
        let g = &jt * &res;
        let mut improved = false;
        for _ in 0..10 {
            let mut a = jtj.clone();
            for k in 0..PARAMS {
                a[(k, k)] += lambda * (jtj[(k, k)] + 1e-6);
            }
            let Some(delta) = a.lu().solve(&(-&g)) else { break };
            let mut q = &p + delta;
            clamp(&mut q);
            let r2 = residuals(&q, left, t);
            let c2 = r2.norm_squared();
            if c2 < cost {
                (p, res, cost) = (q, r2, c2);
                lambda = (lambda * 0.3).max(1e-7);
                improved = true;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    (p, cost)
}

/// Fits the hand model to `targets`, trying both chiralities from a rough initial placement (the
/// wrist at the labelled wrist, the fingers towards the labelled middle finger).
pub fn fit_hand(targets: &FitTargets) -> Option<FittedHand> {
    let wrist = targets.joints[0]?;
    let middle = targets.joints[10].or(targets.joints[12])?;
    let y = (middle - wrist).normalize();
    let side = targets.thumb_side.unwrap_or_else(|| y.cross(&Vector3::z()).normalize());
    let mut best: Option<FittedHand> = None;
    for left in [false, true] {
        // Camera from hand frame with hand y along the fingers and hand x towards the thumb
        // (for a left hand the mirror flips x first).
        let x = (side - y * side.dot(&y)).normalize() * if left { -1.0 } else { 1.0 };
        let frame = Matrix3::from_columns(&[x, y, x.cross(&y)]);
        let rot = Rotation3::from_matrix_unchecked(frame).scaled_axis();
        let mut init = DVector::zeros(PARAMS);
        init.rows_mut(0, 3).copy_from(&rot);
        init.rows_mut(3, 3).copy_from(&wrist);
        init[6] = 1.0;
        init[7] = 1.0;
        let (p, cost) = fit_one(targets, left, init);
        let n = residuals(&p, left, targets).len().max(1) as f64 / 3.0;
        let (rotation, translation, shape, pose) = unpack(&p, left);
        let fitted = FittedHand { shape, pose, rotation, translation, left, rms_mm: (cost / n).sqrt() };
        if best.is_none_or(|b| fitted.rms_mm < b.rms_mm) {
            best = Some(fitted);
        }
    }
    best
}

/// How a render of the fitted hand compares with the real frame.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Realism {
    /// Intersection over union of the hand's silhouettes inside the cube.
    pub silhouette_iou: f64,
    /// Median absolute depth difference where both see a surface inside the cube (mm).
    pub median_residual_mm: f64,
    /// The fit's joint error (mm, root mean square).
    pub fit_rms_mm: f64,
}

/// How [`compare`] renders the fitted hand: the renderer's choices a realism figure is about.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Look {
    /// The sensor model (`None`: the Kinect-like [`SensorEffects`] of earlier versions).
    pub sensor: Option<SensorModel>,
    /// The hand's surface (sharp capsules or blended).
    pub surface: HandSurface,
}

/// Renders `hand` with its forearm stub as `look` says on `camera` (y down, the real frame's
/// size) and compares it with `real` inside the cube of edge `cube_mm` around `centre` (camera
/// mm, y down).
pub fn compare(
    hand: &FittedHand,
    real: &DepthImage,
    camera: &CameraIntrinsics,
    look: Look,
    centre: Vector3<f64>,
    cube_mm: f64,
    seed: u64,
) -> Realism {
    let (w, h) = (real.width(), real.height());
    let mut renderer = Renderer::new(*camera, w, h);
    let joints = hand_model::joints(&hand.shape, &hand.pose);
    let mut flesh = Vec::new();
    hand_model::flesh(&hand.shape, &joints, true, &mut flesh);
    let placed: Vec<_> = flesh.iter().map(|f| f.transformed(&hand.rotation, &hand.translation)).collect();
    renderer.render_smooth(&placed, placed.len(), look.surface.radius_mm());
    let mut rng = Rng::stream(seed, 0);
    match look.sensor {
        Some(model) => renderer.apply_model(model, &mut rng),
        None => renderer.apply_sensor(&SensorEffects::default(), &mut rng),
    }
    let synthetic = renderer.image();
    let cam = renderer.camera();
    let half = cube_mm / 2.0;
    let inside = |img: &DepthImage, u: usize, v: usize| {
        let d = img.at(u, v) as f64;
        if d <= 0.0 {
            return None;
        }
        let q = Vector3::new((u as f64 - cam.cx) * d / cam.fx, (v as f64 - cam.cy) * d / cam.fy, d);
        ((q - centre).abs().max() <= half).then_some(d)
    };
    let (mut both, mut either) = (0usize, 0usize);
    let mut residuals = Vec::new();
    for v in 0..h {
        for u in 0..w {
            match (inside(real, u, v), inside(synthetic, u, v)) {
                (Some(a), Some(b)) => {
                    both += 1;
                    either += 1;
                    residuals.push((a - b).abs());
                }
                (Some(_), None) | (None, Some(_)) => either += 1,
                (None, None) => {}
            }
        }
    }
    residuals.sort_by(f64::total_cmp);
    Realism {
        silhouette_iou: if either == 0 { 0.0 } else { both as f64 / either as f64 },
        median_residual_mm: residuals.get(residuals.len() / 2).copied().unwrap_or(f64::NAN),
        fit_rms_mm: hand.rms_mm,
    }
}

/// The wrist's bend the labels do not give: the fitted hand's forearm turned, within `range`, to
/// where it best covers the real frame's forearm: the highest silhouette IoU that `compare`
/// gives (a [`compare`] of the turned hand with the frame) over a 5 degree grid of
/// flexion-extension and deviation, the straight wrist among them. What the renderer can draw of
/// a frame with that range, as a realism figure: it reads the real frame, so it measures the
/// renderer, never a model.
pub fn fit_wrist(
    hand: &FittedHand,
    range: &WristRange,
    compare: impl Fn(&FittedHand) -> Realism,
) -> (FittedHand, Realism) {
    let [fe, dev] = range.bounds_deg();
    let grid = |[lo, hi]: [f64; 2]| {
        let steps = ((hi - lo) / 5.0).floor() as i64;
        (0..=steps).map(move |k| lo + 5.0 * k as f64).chain([0.0f64.clamp(lo, hi)])
    };
    let mut best: Option<(FittedHand, Realism)> = None;
    for a in grid(fe) {
        for b in grid(dev) {
            let mut turned = *hand;
            turned.shape.wrist = [a.to_radians(), b.to_radians()];
            let m = compare(&turned);
            if best.as_ref().is_none_or(|(_, top)| m.silhouette_iou > top.silhouette_iou) {
                best = Some((turned, m));
            }
        }
    }
    best.expect("a grid holds the straight wrist")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A hand placed and posed by the model, its joints given as labels, is fitted back to them
    /// (sub-millimetre), and its own render compares with itself as a full overlap.
    #[test]
    fn a_model_hand_is_recovered_from_its_joints() {
        let shape = HandShape { palm: 1.05, fingers: [0.95; 5], ..HandShape::default() };
        let mut deg = [0.0; DOF];
        for (i, l) in LIMITS.iter().enumerate() {
            deg[i] = 0.4 * l.max_deg + 0.6 * l.min_deg.max(0.0);
        }
        let pose = HandPose::from_degrees(deg);
        let rotation = *Rotation3::new(Vector3::new(0.3, -0.2, 2.8)).matrix();
        let translation = Vector3::new(20.0, 60.0, 650.0);
        let joints = hand_model::joints(&shape, &pose);
        let placed: Vec<Vector3<f64>> = joints.iter().map(|j| rotation * j + translation).collect();
        let targets = FitTargets {
            joints: std::array::from_fn(|j| Some(placed[j])),
            thumb_side: Some(rotation * Vector3::x()),
        };
        let fit = fit_hand(&targets).unwrap();
        assert!(!fit.left);
        assert!(fit.rms_mm < 1.0, "{}", fit.rms_mm);
        let cam = CameraIntrinsics { fx: 588.0, fy: 587.0, cx: 320.0, cy: 240.0 };
        let mut r = Renderer::new(cam, 640, 480);
        let mut flesh = Vec::new();
        hand_model::flesh(&shape, &joints, true, &mut flesh);
        let prims: Vec<_> = flesh.iter().map(|f| f.transformed(&rotation, &translation)).collect();
        let real = r.render(&prims).clone();
        let centre = placed[0] + rotation * Vector3::new(0.0, 44.0, 0.0);
        let look = Look { sensor: Some(SensorModel::KinectV1), surface: HandSurface::Capsules };
        let m = compare(&fit, &real, &cam, look, centre, 300.0, 1);
        assert!(m.silhouette_iou > 0.85, "{m:?}");
        assert!(m.median_residual_mm < 3.0, "{m:?}");
    }

    /// A frame whose hand is flexed 60 degrees at the wrist: the labels do not say it, the
    /// straight fit's forearm misses the frame's, and the wrist fitted within the anatomical
    /// range finds the bend where the symmetric 30 degrees stops at its limit.
    #[test]
    fn the_wrist_is_turned_to_the_frames_forearm() {
        let bent = HandShape { wrist: [-60f64.to_radians(), 0.0], ..HandShape::default() };
        let pose = HandPose::from_degrees([0.0; DOF]);
        let rotation = *Rotation3::new(Vector3::new(0.2, 0.4, 0.1)).matrix();
        let translation = Vector3::new(0.0, 0.0, 700.0);
        let joints = hand_model::joints(&bent, &pose);
        let mut flesh = Vec::new();
        hand_model::flesh(&bent, &joints, true, &mut flesh);
        let cam = CameraIntrinsics { fx: 588.0, fy: 587.0, cx: 320.0, cy: 240.0 };
        let mut r = Renderer::new(cam, 640, 480);
        let prims: Vec<_> = flesh.iter().map(|f| f.transformed(&rotation, &translation)).collect();
        let real = r.render(&prims).clone();
        let straight =
            FittedHand { shape: HandShape::default(), pose, rotation, translation, left: false, rms_mm: 0.0 };
        let centre = translation + rotation * Vector3::new(0.0, 44.0, 0.0);
        let look = Look { sensor: None, surface: HandSurface::Capsules };
        let before = compare(&straight, &real, &cam, look, centre, 300.0, 1).silhouette_iou;
        let against = |h: &FittedHand| compare(h, &real, &cam, look, centre, 300.0, 1);
        let (wide, m) = fit_wrist(&straight, &WristRange::ANATOMICAL, against);
        assert!((wide.shape.wrist[0].to_degrees() + 60.0).abs() < 2.5, "{:?}", wide.shape.wrist);
        assert!(m.silhouette_iou > before + 0.05, "{} against {before}", m.silhouette_iou);
        let (narrow, n) = fit_wrist(&straight, &WristRange::Symmetric(30.0), against);
        assert!(narrow.shape.wrist[0].to_degrees() >= -30.0 - 1e-9);
        assert!(n.silhouette_iou < m.silhouette_iou, "{} against {}", n.silhouette_iou, m.silhouette_iou);
    }
}
