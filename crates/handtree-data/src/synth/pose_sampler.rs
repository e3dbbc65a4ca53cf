//! Random hands: poses (uniform within limits, correlated grasps, and the gestures fist, point,
//! pinch, open, spread), shapes (palm and finger scales) and viewpoints.

use handtree_core::Rng;
use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::hand_model::{DOF, HandPose, HandShape, LIMITS};

/// How poses are drawn: relative weights of the three kinds, and the noise added to grasps and
/// gestures.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PoseMix {
    /// Weight of poses uniform within the joint limits.
    pub uniform: f64,
    /// Weight of power grasps: every finger flexed by one shared grip amount.
    pub grasp: f64,
    /// Weight of the named gestures.
    pub gesture: f64,
    /// Standard deviation of the per-angle noise around grasps and gestures (degrees).
    pub noise_deg: f64,
}

impl Default for PoseMix {
    fn default() -> Self {
        Self { uniform: 0.25, grasp: 0.25, gesture: 0.5, noise_deg: 10.0 }
    }
}

/// The named gestures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Gesture {
    /// All fingers curled, thumb over them.
    Fist,
    /// Index extended, the others curled.
    Point,
    /// Thumb and index tips brought together.
    Pinch,
    /// Flat open hand.
    Open,
    /// Open hand, fingers spread.
    Spread,
}

impl Gesture {
    /// All gestures.
    pub const ALL: [Gesture; 5] =
        [Gesture::Fist, Gesture::Point, Gesture::Pinch, Gesture::Open, Gesture::Spread];

    /// The gesture's pose (degrees per DOF, see `LIMITS`).
    pub fn degrees(self) -> [f64; DOF] {
        // Per finger (MCP flex, abduction, PIP flex, DIP flex); thumb (CMC flex, abd, opp, MCP, IP).
        let curled = [85.0, 0.0, 100.0, 60.0];
        let straight = [0.0, 0.0, 0.0, 0.0];
        let (thumb, fingers): ([f64; 5], [[f64; 4]; 4]) = match self {
            Gesture::Fist => ([30.0, 40.0, 50.0, 50.0, 40.0], [curled; 4]),
            Gesture::Point => ([30.0, 40.0, 50.0, 45.0, 35.0], [straight, curled, curled, curled]),
            Gesture::Pinch => (
                [25.0, 45.0, 50.0, 20.0, 20.0],
                [
                    [40.0, 0.0, 50.0, 30.0],
                    [20.0, 0.0, 25.0, 15.0],
                    [15.0, 0.0, 20.0, 10.0],
                    [10.0, 0.0, 15.0, 10.0],
                ],
            ),
            Gesture::Open => (
                [0.0, 10.0, 10.0, 5.0, 5.0],
                [[0.0, -3.0, 0.0, 0.0], straight, [0.0, 3.0, 0.0, 0.0], [0.0, 5.0, 0.0, 0.0]],
            ),
            Gesture::Spread => (
                [-15.0, 20.0, 0.0, 0.0, 0.0],
                [
                    [-5.0, -15.0, 0.0, 0.0],
                    [-5.0, 0.0, 0.0, 0.0],
                    [-5.0, 12.0, 0.0, 0.0],
                    [-5.0, 22.0, 0.0, 0.0],
                ],
            ),
        };
        let mut out = [0.0; DOF];
        out[..5].copy_from_slice(&thumb);
        for (i, f) in fingers.iter().enumerate() {
            out[5 + 4 * i..9 + 4 * i].copy_from_slice(f);
        }
        out
    }
}

/// Draws a pose.
pub fn sample_pose(rng: &mut Rng, mix: &PoseMix) -> HandPose {
    let noisy = |rng: &mut Rng, deg: [f64; DOF]| {
        let mut d = deg;
        d.iter_mut().for_each(|a| *a += mix.noise_deg * rng.normal());
        HandPose::from_degrees(d).clamped()
    };
    match rng.weighted(&[mix.uniform, mix.grasp, mix.gesture]) {
        0 => {
            HandPose::from_degrees(std::array::from_fn(|i| rng.uniform(LIMITS[i].min_deg, LIMITS[i].max_deg)))
        }
        1 => {
            let g = rng.unit();
            let finger = [80.0 * g, 0.0, 100.0 * g, 65.0 * g];
            let thumb = [30.0 * g, 20.0 + 30.0 * g, 50.0 * g, 45.0 * g, 40.0 * g];
            let mut d = [0.0; DOF];
            d[..5].copy_from_slice(&thumb);
            for i in 0..4 {
                d[5 + 4 * i..9 + 4 * i].copy_from_slice(&finger);
            }
            noisy(rng, d)
        }
        _ => {
            let g = Gesture::ALL[rng.below(Gesture::ALL.len())];
            noisy(rng, g.degrees())
        }
    }
}

/// Ranges of the per-sample body proportions.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ShapeRange {
    /// Palm scale range.
    pub palm: [f64; 2],
    /// Finger-length scale range (one draw per hand, then a per-finger jitter, kept in range).
    pub fingers: [f64; 2],
    /// Relative per-finger jitter of the finger scale.
    pub finger_jitter: f64,
    /// Thickness scale range.
    pub thickness: [f64; 2],
    /// Wrist flexion/deviation range (degrees, symmetric).
    pub wrist_deg: f64,
}

impl Default for ShapeRange {
    fn default() -> Self {
        Self {
            palm: [0.85, 1.15],
            fingers: [0.85, 1.15],
            finger_jitter: 0.04,
            thickness: [0.9, 1.1],
            wrist_deg: 30.0,
        }
    }
}

/// Draws a hand shape.
pub fn sample_shape(rng: &mut Rng, r: &ShapeRange) -> HandShape {
    let base = rng.uniform(r.fingers[0], r.fingers[1]);
    HandShape {
        palm: rng.uniform(r.palm[0], r.palm[1]),
        fingers: std::array::from_fn(|_| {
            (base * (1.0 + r.finger_jitter * rng.uniform(-1.0, 1.0))).clamp(r.fingers[0], r.fingers[1])
        }),
        thickness: rng.uniform(r.thickness[0], r.thickness[1]),
        wrist: [
            rng.uniform(-r.wrist_deg, r.wrist_deg).to_radians(),
            rng.uniform(-r.wrist_deg, r.wrist_deg).to_radians() * 0.5,
        ],
    }
}

/// Which viewpoints are drawn.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ViewRange {
    /// Any rotation (uniform over SO(3)): every viewpoint, as SyntheticHand.
    Sphere,
    /// Rotations around the canonical view (palm towards the camera, fingers up), uniform in
    /// each range (degrees): roll in the image plane, pitch and yaw out of it.
    Around {
        /// In-plane rotation range (±).
        roll_deg: f64,
        /// Rotation about the camera's x axis (±).
        pitch_deg: f64,
        /// Rotation about the camera's y axis (±).
        yaw_deg: f64,
    },
}

impl Default for ViewRange {
    fn default() -> Self {
        ViewRange::Around { roll_deg: 60.0, pitch_deg: 40.0, yaw_deg: 60.0 }
    }
}

/// The canonical view in the y-down camera frame: hand x (thumb) to the right, y (fingers) up
/// in the image, z (palm normal) towards the camera.
pub fn canonical_view() -> Matrix3<f64> {
    Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0))
}

/// Draws a rotation from the hand frame to the (y-down) camera frame.
pub fn sample_rotation(rng: &mut Rng, view: &ViewRange) -> Matrix3<f64> {
    match *view {
        ViewRange::Sphere => {
            // Shoemake's uniform unit quaternion.
            let (u1, u2, u3) = (rng.unit(), rng.unit(), rng.unit());
            let tau = std::f64::consts::TAU;
            let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
            let q = Quaternion::new(
                b * (tau * u3).cos(),
                a * (tau * u2).sin(),
                a * (tau * u2).cos(),
                b * (tau * u3).sin(),
            );
            *UnitQuaternion::from_quaternion(q).to_rotation_matrix().matrix()
        }
        ViewRange::Around { roll_deg, pitch_deg, yaw_deg } => {
            let mut angle = |r: f64| rng.uniform(-r, r).to_radians();
            let (roll, pitch, yaw) = (angle(roll_deg), angle(pitch_deg), angle(yaw_deg));
            let r = Rotation3::from_axis_angle(&Vector3::z_axis(), roll)
                * Rotation3::from_axis_angle(&Vector3::y_axis(), yaw)
                * Rotation3::from_axis_angle(&Vector3::x_axis(), pitch);
            r.matrix() * canonical_view()
        }
    }
}
