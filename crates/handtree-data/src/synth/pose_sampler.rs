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
    /// Where the forearm points from the hand: the wrist's flexion-extension and deviation
    /// (degrees). A number is the symmetric range every run before [`WristRange::Anatomical`]
    /// drew.
    pub wrist_deg: WristRange,
}

/// The wrist angles a shape draws (degrees), uniform in each range. The hand model bends its
/// forearm by them (`hand_model::forearm_direction`): the labels stay on the hand, but the arm's
/// direction in the crop, which the upright crops turn by (`handtree_core::upright`), moves.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum WristRange {
    /// ±d of flexion-extension and ±d/2 of deviation (`wrist_deg = 30.0`).
    Symmetric(f64),
    /// Each direction to its own limit
    /// (`wrist_deg = { flexion = 80.0, extension = 70.0, radial = 20.0, ulnar = 30.0 }`).
    Anatomical(WristLimits),
}

/// A wrist's range of motion in each direction (degrees from straight, each in [0, 90]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WristLimits {
    /// Palmar flexion: the hand bent towards the palm.
    pub flexion: f64,
    /// Extension (dorsiflexion): the hand bent towards its back.
    pub extension: f64,
    /// Radial deviation: the hand bent towards the thumb, in the palm's plane.
    pub radial: f64,
    /// Ulnar deviation: the hand bent towards the little finger.
    pub ulnar: f64,
}

impl WristRange {
    /// The adult wrist's normal range of motion (the American Academy of Orthopaedic Surgeons'
    /// values: flexion 80, extension 70, radial deviation 20, ulnar deviation 30 degrees). Real
    /// captures show it whole: a hand flexed down from a level forearm, seen from its back, is
    /// among NYU's test frames, where the symmetric 30 degrees never turns a hand past 30
    /// degrees from its forearm.
    pub const ANATOMICAL: WristRange =
        WristRange::Anatomical(WristLimits { flexion: 80.0, extension: 70.0, radial: 20.0, ulnar: 30.0 });

    /// `[low, high]` of flexion-extension and of deviation (degrees), in the signs
    /// `HandShape::wrist` takes: positive towards extension and towards the radial side.
    pub fn bounds_deg(&self) -> [[f64; 2]; 2] {
        match *self {
            WristRange::Symmetric(d) => [[-d, d], [-d / 2.0, d / 2.0]],
            WristRange::Anatomical(l) => [[-l.flexion, l.extension], [-l.ulnar, l.radial]],
        }
    }

    /// Draws `[flexion-extension, deviation]` in radians as `HandShape::wrist` takes them,
    /// uniform within [`Self::bounds_deg`]. The symmetric range draws as every run before it did
    /// (the same draws; halving the range is exact, so the same values).
    pub fn sample(&self, rng: &mut Rng) -> [f64; 2] {
        self.bounds_deg().map(|[lo, hi]| rng.uniform(lo, hi).to_radians())
    }

    /// Every limit finite and within [0, 90] degrees.
    pub fn validate(&self) -> Result<(), String> {
        let limits = match *self {
            WristRange::Symmetric(d) => vec![("wrist_deg", d)],
            WristRange::Anatomical(l) => vec![
                ("wrist_deg.flexion", l.flexion),
                ("wrist_deg.extension", l.extension),
                ("wrist_deg.radial", l.radial),
                ("wrist_deg.ulnar", l.ulnar),
            ],
        };
        for (name, v) in limits {
            if !(v.is_finite() && (0.0..=90.0).contains(&v)) {
                return Err(format!("shape.{name} must lie within 0-90 degrees, got {v}"));
            }
        }
        Ok(())
    }
}

impl ShapeRange {
    /// Small to large adults. Finger breadths at the PIP joint run from about 16 mm (small
    /// women) to 23 mm (large men) in hand anthropometry, the model's nominal index PIP being
    /// 17 mm: thickness 0.95-1.35 (palm thickness 25-35 mm likewise); palm and finger lengths as
    /// the default (0.85-1.15 of a 190 mm hand).
    pub const ADULT: ShapeRange = ShapeRange {
        palm: [0.85, 1.15],
        fingers: [0.85, 1.15],
        finger_jitter: 0.04,
        thickness: [0.95, 1.35],
        wrist_deg: WristRange::Symmetric(30.0),
    };
}

impl Default for ShapeRange {
    fn default() -> Self {
        Self {
            palm: [0.85, 1.15],
            fingers: [0.85, 1.15],
            finger_jitter: 0.04,
            thickness: [0.9, 1.1],
            wrist_deg: WristRange::Symmetric(30.0),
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
        wrist: r.wrist_deg.sample(rng),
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
    /// The views of use: a third-person camera at any in-plane rotation (fingers down and
    /// sideways included) and out-of-plane turns up to side and edge-on views (uniform in each
    /// range, degrees, as [`ViewRange::Around`]), and, with probability `egocentric`, a camera
    /// above and behind the hand (a head-mounted one): the back of the hand towards it, the
    /// fingers pointing away, the forearm coming from the camera's side.
    Wide {
        /// In-plane rotation range (±; 180 for every one).
        roll_deg: f64,
        /// Rotation about the camera's x axis (±).
        pitch_deg: f64,
        /// Rotation about the camera's y axis (±; 90 and beyond gives edge-on views).
        yaw_deg: f64,
        /// Probability of an egocentric view.
        egocentric: f64,
        /// Share of the third-person views whose pitch and yaw are drawn within the frontal
        /// range ([`FRONTAL_PITCH_DEG`], [`FRONTAL_YAW_DEG`]: today's hand-only views) instead
        /// of the whole of `pitch_deg` and `yaw_deg`; the roll keeps its range. Real captures
        /// see most hands near the front and fewer edge-on: 0 draws the angles uniformly over
        /// the whole ranges, as every run before this setting (left out of files then).
        #[serde(default, skip_serializing_if = "is_zero")]
        frontal: f64,
    },
}

/// Pitch (±, degrees) of a frontal draw of [`ViewRange::Wide`]: the range of today's hand-only
/// views ([`ViewRange::default`]).
pub const FRONTAL_PITCH_DEG: f64 = 40.0;
/// Yaw (±, degrees) of a frontal draw of [`ViewRange::Wide`], as [`FRONTAL_PITCH_DEG`].
pub const FRONTAL_YAW_DEG: f64 = 60.0;

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

impl ViewRange {
    /// The views of use, as trained by the realistic scenes: every roll, up to 100 degrees of
    /// yaw, 60 of pitch, one view in five egocentric.
    pub const WIDE: ViewRange =
        ViewRange::Wide { roll_deg: 180.0, pitch_deg: 60.0, yaw_deg: 100.0, egocentric: 0.2, frontal: 0.0 };

    /// Checks the ranges: angles finite and non-negative, a probability in [0, 1].
    pub fn validate(&self) -> Result<(), String> {
        let (angles, p) = match *self {
            ViewRange::Sphere => return Ok(()),
            ViewRange::Around { roll_deg, pitch_deg, yaw_deg } => ([roll_deg, pitch_deg, yaw_deg], 0.0),
            ViewRange::Wide { roll_deg, pitch_deg, yaw_deg, egocentric, frontal } => {
                if !(0.0..=1.0).contains(&frontal) {
                    return Err(format!("view.frontal must be a share in [0, 1], got {frontal}"));
                }
                ([roll_deg, pitch_deg, yaw_deg], egocentric)
            }
        };
        if angles.iter().any(|a| !a.is_finite() || *a < 0.0 || *a > 180.0) {
            return Err(format!("view ranges must lie in [0, 180] degrees, got {angles:?}"));
        }
        if !(0.0..=1.0).contains(&p) {
            return Err(format!("view.egocentric must be a probability in [0, 1], got {p}"));
        }
        Ok(())
    }
}

/// A drawn view: the rotation from the hand frame to the (y-down) camera frame, and whether the
/// camera looks from behind the hand (egocentric: the forearm comes towards the camera).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    /// Camera from hand frame.
    pub rotation: Matrix3<f64>,
    /// An egocentric view.
    pub egocentric: bool,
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
    sample_view(rng, view).rotation
}

/// The turn about the camera's axes: roll (z), then yaw (y), then pitch (x), degrees.
fn turned(roll: f64, pitch: f64, yaw: f64) -> Matrix3<f64> {
    let r = Rotation3::from_axis_angle(&Vector3::z_axis(), roll.to_radians())
        * Rotation3::from_axis_angle(&Vector3::y_axis(), yaw.to_radians())
        * Rotation3::from_axis_angle(&Vector3::x_axis(), pitch.to_radians());
    *r.matrix()
}

/// Draws a view.
pub fn sample_view(rng: &mut Rng, view: &ViewRange) -> View {
    let third_person = |rotation| View { rotation, egocentric: false };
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
            third_person(*UnitQuaternion::from_quaternion(q).to_rotation_matrix().matrix())
        }
        ViewRange::Around { roll_deg, pitch_deg, yaw_deg } => {
            let mut angle = |r: f64| rng.uniform(-r, r);
            let (roll, pitch, yaw) = (angle(roll_deg), angle(pitch_deg), angle(yaw_deg));
            third_person(turned(roll, pitch, yaw) * canonical_view())
        }
        ViewRange::Wide { roll_deg, pitch_deg, yaw_deg, egocentric, frontal } => {
            if rng.chance(egocentric) {
                // The back of the hand towards the camera (canonical view turned half about the
                // camera's y axis), tipped so that the fingers point away and up in the image;
                // then a roll and the forearm's pronation (a turn about the hand's own y axis).
                let back = turned(0.0, 0.0, 180.0) * canonical_view();
                let tip = rng.uniform(25.0, 75.0);
                let roll = rng.uniform(-35.0, 35.0);
                let pronation =
                    Rotation3::from_axis_angle(&Vector3::y_axis(), rng.uniform(-70.0, 70.0).to_radians());
                View { rotation: turned(roll, -tip, 0.0) * back * pronation.matrix(), egocentric: true }
            } else {
                // No draw for the share where it is 0: the streams of earlier runs stay as they were.
                let near = frontal > 0.0 && rng.chance(frontal);
                let (pitch_deg, yaw_deg) = if near {
                    (pitch_deg.min(FRONTAL_PITCH_DEG), yaw_deg.min(FRONTAL_YAW_DEG))
                } else {
                    (pitch_deg, yaw_deg)
                };
                let mut angle = |r: f64| rng.uniform(-r, r);
                let (roll, pitch, yaw) = (angle(roll_deg), angle(pitch_deg), angle(yaw_deg));
                third_person(turned(roll, pitch, yaw) * canonical_view())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An egocentric view shows the back of the hand, fingers away from the camera and the
    /// forearm coming towards it; the wide third-person views reach fingers-down rolls.
    #[test]
    fn egocentric_views_look_from_behind_the_hand() {
        let mut rng = Rng::stream(3, 0);
        let ego = ViewRange::Wide {
            roll_deg: 180.0,
            pitch_deg: 60.0,
            yaw_deg: 100.0,
            egocentric: 1.0,
            frontal: 0.0,
        };
        let mut fingers_down = false;
        for _ in 0..200 {
            let v = sample_view(&mut rng, &ego);
            assert!(v.egocentric);
            let fingers = v.rotation * Vector3::y();
            let forearm = -fingers;
            assert!(fingers.z > 0.3, "{fingers:?}");
            assert!(forearm.z < -0.3, "{forearm:?}");
            let third = sample_view(&mut rng, &ViewRange::WIDE);
            if !third.egocentric && (third.rotation * Vector3::y()).y > 0.5 {
                fingers_down = true; // y is down in the camera frame
            }
        }
        assert!(fingers_down, "no fingers-down view in 200 wide draws");
        assert!(
            ViewRange::Wide { roll_deg: 200.0, pitch_deg: 0.0, yaw_deg: 0.0, egocentric: 0.0, frontal: 0.0 }
                .validate()
                .is_err()
        );
        assert!(
            ViewRange::Wide { roll_deg: 10.0, pitch_deg: 0.0, yaw_deg: 0.0, egocentric: 1.5, frontal: 0.0 }
                .validate()
                .is_err()
        );
        assert!(ViewRange::WIDE.validate().is_ok());
    }

    /// A frontal share draws that share of the third-person views within today's pitch and
    /// yaw (the palm normal within their bound of the camera's axis), the rest over the whole
    /// ranges; a share of 0 is the uniform draw and is left out of files.
    #[test]
    fn a_frontal_share_keeps_that_share_of_views_near_the_front() {
        let wide = |frontal| ViewRange::Wide {
            roll_deg: 180.0,
            pitch_deg: 60.0,
            yaw_deg: 100.0,
            egocentric: 0.0,
            frontal,
        };
        // cos(pitch) cos(yaw) at the frontal range's corner: the palm normal's least z.
        let bound = FRONTAL_PITCH_DEG.to_radians().cos() * FRONTAL_YAW_DEG.to_radians().cos();
        let outside = |frontal: f64| {
            let mut rng = Rng::stream(11, 0);
            let n = 4000;
            let out = (0..n)
                .filter(|_| {
                    let v = sample_view(&mut rng, &wide(frontal));
                    -(v.rotation * Vector3::z()).z < bound - 1e-9
                })
                .count();
            out as f64 / n as f64
        };
        assert_eq!(outside(1.0), 0.0);
        let (all, half) = (outside(0.0), outside(0.5));
        assert!(all > 0.3, "{all}");
        assert!((half - all / 2.0).abs() < 0.04, "{half} against {all}");
        let e = wide(1.5).validate().unwrap_err();
        assert!(e.contains("view.frontal"), "{e}");
        #[derive(Serialize, Deserialize)]
        struct Holder {
            view: ViewRange,
        }
        let text = toml::to_string(&Holder { view: ViewRange::WIDE }).unwrap();
        assert!(!text.contains("frontal"), "{text}");
        let read: Holder = toml::from_str(&text).unwrap();
        assert_eq!(read.view, ViewRange::WIDE);
        let half: Holder = toml::from_str(&toml::to_string(&Holder { view: wide(0.5) }).unwrap()).unwrap();
        assert_eq!(half.view, wide(0.5));
    }
}
