//! What a depth camera sees around a hand: the arm up to the shoulder, a torso and head behind
//! the hand, a wall or a table, an object near or in front of the hand, a second hand. The
//! labels stay on the hand alone; the surroundings only add surfaces to the z-buffer (so they
//! occlude joints, and the localisation has to find the hand among them).
//!
//! Camera frame (renderer's): x right, y down, z forward, mm. Sizes are adult ranges
//! (shoulder half-width 150-210 mm, torso half-height 240-300 mm, head 70-85 by 90-110 mm).

use handtree_core::Rng;
use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

use super::render::Primitive;

/// What surrounds the hand. Every part can be switched off (its probability 0 or `arm =
/// false`) for an ablation; [`SceneConfig::HAND_ONLY`] is the hand and its forearm stub alone.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SceneConfig {
    /// The forearm to the elbow and the upper arm to the shoulder (on the body where there is
    /// one), instead of a 220 mm stub.
    pub arm: bool,
    /// Probability of a torso and head behind the hand (third-person views only).
    pub body: f64,
    /// Range of the torso's front surface behind the palm centre (mm).
    pub body_behind_mm: [f64; 2],
    /// Probability of a plane: a wall behind the hand or a table below it (even odds).
    pub plane: f64,
    /// Probability of an object (ball, cylinder or block) near the hand.
    pub object: f64,
    /// Of the objects, the share placed between the camera and the hand, partly occluding it.
    pub object_in_front: f64,
    /// Probability of a second (unlabelled) hand beside the first.
    pub second_hand: f64,
    /// The body stands within its arm's reach of the hand: its shoulder an upper arm's length
    /// ([`UPPER_ARM_MM`] times the hand's scale) from the elbow, the body moved from where it was
    /// drawn along the line from the elbow to that shoulder, frame by frame in a sequence (the
    /// person follows the hand), and never nearer than [`MIN_BODY_BEHIND_MM`] behind the palm
    /// ([`body_shift`]). Off (what a file without the key reads, as every run folder written
    /// before 2026-12-24 does): the upper arm runs from the elbow to the shoulder wherever the body
    /// was drawn (466 mm median and up to 877 mm over 2000 realistic frames, more in a sequence,
    /// whose body stays where its first frame's hand put it; docs/real.md).
    pub reach: bool,
}

impl SceneConfig {
    /// The hand and its forearm stub alone, on no background: the distribution every run was
    /// trained on before the scenes (and the default of configurations that do not name one).
    pub const HAND_ONLY: SceneConfig = SceneConfig {
        arm: false,
        body: 0.0,
        body_behind_mm: [150.0, 600.0],
        plane: 0.0,
        object: 0.0,
        object_in_front: 0.0,
        second_hand: 0.0,
        reach: false,
    };

    /// Scenes as a depth camera sees them in use: the whole arm, a body behind the hand in
    /// three views of four, a wall or table in half, an object in one of four (a third of them
    /// in front of the hand), a second hand in one of ten.
    pub const REALISTIC: SceneConfig = SceneConfig {
        arm: true,
        body: 0.75,
        body_behind_mm: [150.0, 600.0],
        plane: 0.5,
        object: 0.25,
        object_in_front: 0.35,
        second_hand: 0.1,
        reach: true,
    };

    /// Whether this is [`SceneConfig::HAND_ONLY`] (whatever `reach` says: with no body it moves
    /// nothing).
    pub fn is_hand_only(&self) -> bool {
        Self { reach: false, ..*self } == Self::HAND_ONLY
    }

    /// Checks every setting: probabilities in [0, 1], a body range of 50-2000 mm, low <= high.
    pub fn validate(&self) -> Result<(), String> {
        for (name, p) in [
            ("body", self.body),
            ("plane", self.plane),
            ("object", self.object),
            ("object_in_front", self.object_in_front),
            ("second_hand", self.second_hand),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return Err(format!("scene.{name} must be a probability in [0, 1], got {p}"));
            }
        }
        let [lo, hi] = self.body_behind_mm;
        if !(50.0..=2000.0).contains(&lo) || !(50.0..=2000.0).contains(&hi) || lo > hi {
            return Err(format!(
                "scene.body_behind_mm must be [low, high] within 50-2000 mm, got {:?}",
                self.body_behind_mm
            ));
        }
        Ok(())
    }
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self::HAND_ONLY
    }
}

/// Where the labelled hand is, for placing its surroundings (camera mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandInView {
    /// The palm centre.
    pub palm: Vector3<f64>,
    /// The wrist.
    pub wrist: Vector3<f64>,
    /// Unit direction of the forearm from the wrist.
    pub forearm: Vector3<f64>,
    /// The palm scale of the hand (arm lengths follow it).
    pub scale: f64,
    /// The lowest point of the hand in the image (largest y, y down), for a table under it.
    pub lowest_y: f64,
    /// A left hand (the body stands on the other side).
    pub left: bool,
    /// The camera looks from behind the hand (no body in view).
    pub egocentric: bool,
}

/// The fixed part of a scene around a hand: surfaces, and the shoulder the arm reaches to.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Surroundings {
    /// Torso, head, plane and object (camera mm).
    pub primitives: Vec<Primitive>,
    /// Where a second hand's palm centre goes, if there is one.
    pub second_hand_at: Option<Vector3<f64>>,
    /// The shoulder of the labelled hand's arm, on the body where there is one, as drawn.
    pub shoulder: Option<Vector3<f64>>,
    /// The body's surfaces (torso, neck, head) among `primitives`, and its torso's front depth as
    /// drawn (camera mm): what [`body_shift`] moves.
    pub body: Option<(std::ops::Range<usize>, f64)>,
}

/// Nearest depth a surface of the scene is placed at (mm): nothing nearer than a depth camera's
/// minimum range.
const NEAREST_MM: f64 = 150.0;

/// The upper arm, elbow to shoulder joint, for a palm scale of 1 (mm): 1.17 times the forearm's
/// 260 mm, as adults' upper arms (acromion to radiale, about 300-340 mm in men and 280-310 mm in
/// women) are to their forearms.
pub const UPPER_ARM_MM: f64 = 305.0;

/// Least depth of the torso's front behind the palm centre once the body stands within reach
/// (mm): a hand held just in front of the chest.
pub const MIN_BODY_BEHIND_MM: f64 = 100.0;

fn turn(axis: Vector3<f64>, deg: f64) -> Matrix3<f64> {
    *Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), deg.to_radians()).matrix()
}

/// The elbow of a hand placed as `hand`: the forearm (260 mm for a palm scale of 1) from the
/// wrist, pulled in so that it stays in front of the camera.
pub fn elbow(hand: &HandInView) -> Vector3<f64> {
    let mut e = hand.wrist + hand.forearm * 260.0 * hand.scale;
    if e.z < NEAREST_MM * 0.5 && hand.forearm.z < 0.0 {
        // Egocentric: the arm reaches towards the camera; end it where the camera stops seeing.
        let t = (hand.wrist.z - NEAREST_MM * 0.5) / -hand.forearm.z;
        e = hand.wrist + hand.forearm * t.max(0.0);
    }
    e
}

impl Surroundings {
    /// Nothing around the hand (the primitives' storage is kept).
    pub fn clear(&mut self) {
        self.primitives.clear();
        self.second_hand_at = None;
        self.shoulder = None;
        self.body = None;
    }

    /// Appends the surroundings' surfaces to `out`, the body's moved by `shift` (camera mm; from
    /// [`body_shift`]).
    pub fn place_into(&self, shift: Vector3<f64>, out: &mut Vec<Primitive>) {
        let body = self.body.as_ref().map_or(0..0, |(range, _)| range.clone());
        let still = Matrix3::identity();
        out.extend(
            self.primitives
                .iter()
                .enumerate()
                .map(|(i, p)| if body.contains(&i) { p.transformed(&still, &shift) } else { *p }),
        );
    }
}

/// How far the body of `s` moves (camera mm) to stand within its arm's reach of the hand placed
/// as `hand` ([`SceneConfig::reach`]): its shoulder goes onto the sphere of an upper arm's length
/// around the elbow, along the line from the elbow to where the shoulder was drawn, and the torso
/// stays [`MIN_BODY_BEHIND_MM`] or more behind the palm (where that holds the body back, the
/// upper arm's length is what is left). Zero without a body, without the arm, or with `reach`
/// off.
pub fn body_shift(config: &SceneConfig, hand: &HandInView, s: &Surroundings) -> Vector3<f64> {
    let (Some(shoulder), Some((_, front_z))) = (s.shoulder, &s.body) else { return Vector3::zeros() };
    if !(config.reach && config.arm) {
        return Vector3::zeros();
    }
    let e = elbow(hand);
    let upper = UPPER_ARM_MM * hand.scale;
    let along = shoulder - e;
    let length = along.norm();
    let reached = if length > 1e-6 { e + along * (upper / length) } else { e + Vector3::z() * upper };
    let mut shift = reached - shoulder;
    shift.z = shift.z.max(hand.palm.z + MIN_BODY_BEHIND_MM - front_z);
    shift
}

/// Draws the surroundings of `hand` from `rng` into `out` (cleared first; no allocation once its
/// storage has grown).
pub fn surroundings(config: &SceneConfig, rng: &mut Rng, hand: &HandInView, out: &mut Surroundings) {
    out.clear();
    let elbow = elbow(hand);
    // The body: a torso facing the camera (turned up to 30 degrees, leaning up to 10), the arm's
    // shoulder on its outer top corner, a head above it.
    let mut torso_back = None;
    if !hand.egocentric && rng.chance(config.body) {
        let behind = rng.uniform(config.body_behind_mm[0], config.body_behind_mm[1]);
        let (half_w, half_h, half_d) =
            (rng.uniform(150.0, 210.0), rng.uniform(240.0, 300.0), rng.uniform(90.0, 125.0));
        let side = if hand.left { 1.0 } else { -1.0 } * if rng.chance(0.8) { 1.0 } else { -1.0 };
        let facing =
            turn(Vector3::y(), rng.uniform(-30.0, 30.0)) * turn(Vector3::x(), rng.uniform(-10.0, 10.0));
        let front_z = hand.palm.z + behind;
        let first = out.primitives.len();
        // The shoulder lies beside and above the elbow; the torso hangs from it.
        let shoulder_offset = facing * Vector3::new(-side * half_w * 0.85, -half_h * 0.8, 0.0);
        let centre = Vector3::new(
            elbow.x + side * rng.uniform(60.0, 260.0),
            elbow.y + rng.uniform(-40.0, 260.0),
            front_z + half_d,
        );
        out.shoulder = Some(centre + shoulder_offset);
        out.primitives.push(Primitive::ellipsoid(
            centre,
            facing.transpose(),
            Vector3::new(half_w, half_h, half_d),
        ));
        // Neck and head.
        let neck = centre + facing * Vector3::new(0.0, -half_h, 0.0);
        let head_r =
            Vector3::new(rng.uniform(70.0, 85.0), rng.uniform(90.0, 110.0), rng.uniform(85.0, 100.0));
        let head = neck + facing * Vector3::new(rng.uniform(-15.0, 15.0), -(head_r.y + 40.0), 0.0);
        out.primitives.push(Primitive::round_cone(neck, head, 50.0, 45.0));
        out.primitives.push(Primitive::ellipsoid(head, facing.transpose(), head_r));
        out.body = Some((first..out.primitives.len(), front_z));
        torso_back = Some(centre.z + half_d);
    }
    // A wall behind everything, or a table below the hand.
    if rng.chance(config.plane) {
        if rng.chance(0.5) {
            let z = (hand.palm.z + rng.uniform(250.0, 1400.0)).max(torso_back.map_or(0.0, |b| b + 40.0));
            let normal = turn(Vector3::x(), rng.uniform(-20.0, 20.0))
                * turn(Vector3::y(), rng.uniform(-25.0, 25.0))
                * Vector3::new(0.0, 0.0, -1.0);
            out.primitives.push(Primitive::plane(Vector3::new(hand.palm.x, hand.palm.y, z), normal, 0.0));
        } else {
            let below = hand.lowest_y + rng.uniform(30.0, 250.0);
            let normal = turn(Vector3::x(), rng.uniform(-25.0, 10.0))
                * turn(Vector3::z(), rng.uniform(-15.0, 15.0))
                * Vector3::new(0.0, -1.0, 0.0);
            let point = Vector3::new(hand.palm.x, below, hand.palm.z);
            // The camera stays above the table (by 50 mm at least): a tilted plane would
            // otherwise rise in front of the camera. Its front edge lies 0-300 mm in front of
            // the palm: a table the hand is held over, not a floor reaching to the camera.
            let edge = hand.palm.z - rng.uniform(0.0, 300.0);
            if normal.dot(&(-point)) > 50.0 {
                out.primitives.push(Primitive::plane(point, normal, edge.max(NEAREST_MM)));
            }
        }
    }
    // An object: beside the hand, or between it and the camera, partly over it.
    if rng.chance(config.object) {
        let in_front = rng.chance(config.object_in_front);
        let angle = rng.uniform(0.0, std::f64::consts::TAU);
        let (lateral, dz) = if in_front {
            (rng.uniform(40.0, 130.0), -rng.uniform(70.0, 250.0))
        } else {
            (rng.uniform(130.0, 260.0), rng.uniform(-120.0, 150.0))
        };
        let mut at = hand.palm + Vector3::new(lateral * angle.cos(), lateral * angle.sin(), dz);
        at.z = at.z.max(NEAREST_MM + 80.0);
        let axes = turn(Vector3::new(rng.normal(), rng.normal(), rng.normal()), rng.uniform(0.0, 180.0));
        // Objects in front are smaller (a pen, a cup, a ball), so that they cover part of the
        // hand, not all of it.
        let size = if in_front { 0.55 } else { 1.0 };
        out.primitives.push(match rng.below(3) {
            0 => {
                let r = rng.uniform(25.0, 70.0) * size;
                Primitive::round_cone(at, at, r, r)
            }
            1 => {
                let (r, half) = (rng.uniform(18.0, 45.0) * size, rng.uniform(40.0, 110.0));
                let axis = axes * Vector3::z() * half;
                Primitive::round_cone(at - axis, at + axis, r, r)
            }
            _ => Primitive::ellipsoid(
                at,
                axes,
                Vector3::new(rng.uniform(30.0, 90.0), rng.uniform(30.0, 90.0), rng.uniform(15.0, 60.0))
                    * size,
            ),
        });
    }
    if rng.chance(config.second_hand) {
        let side = if rng.chance(0.5) { 1.0 } else { -1.0 };
        out.second_hand_at = Some(
            hand.palm
                + Vector3::new(
                    side * rng.uniform(170.0, 320.0),
                    rng.uniform(-90.0, 90.0),
                    rng.uniform(-80.0, 160.0),
                ),
        );
    }
}

/// The arm of a hand placed as `hand` (camera mm): the forearm from the wrist to the elbow and
/// the upper arm from the elbow to `shoulder` (or, with no body in view, on for 700 mm away
/// from the camera, to a body out of the picture: an arm never ends in the air), appended to
/// `out`. Radii: wrist 26, elbow 36, shoulder 48 mm (times the scale).
pub fn arm(hand: &HandInView, shoulder: Option<Vector3<f64>>, out: &mut Vec<Primitive>) {
    let s = hand.scale;
    let elbow = elbow(hand);
    out.push(Primitive::round_cone(hand.wrist, elbow, 26.0 * s, 36.0 * s));
    let end = shoulder.unwrap_or_else(|| {
        let mut dir = hand.forearm;
        if hand.egocentric {
            // The upper arm hangs from a shoulder below and behind the camera: bent down at
            // the elbow, out of the picture's bottom, never across the line of sight.
            dir.y += 1.2;
        } else {
            // The upper arm goes on away from the camera, bent at the elbow.
            dir.z = dir.z.max(0.3);
        }
        let dir = dir.normalize();
        let mut length = 700.0 * s;
        if dir.z < 0.0 {
            // Towards the camera (egocentric): on until the camera stops seeing it, so that
            // the arm leaves the picture instead of ending in the air.
            length = length.min((elbow.z - NEAREST_MM * 0.5) / -dir.z).max(0.0);
        }
        elbow + dir * length
    });
    if end.z >= NEAREST_MM * 0.5 - 1e-9 && (end - elbow).norm() > 1.0 {
        out.push(Primitive::round_cone(elbow, end, 36.0 * s, 48.0 * s));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hand() -> HandInView {
        HandInView {
            palm: Vector3::new(0.0, 0.0, 700.0),
            wrist: Vector3::new(0.0, 80.0, 710.0),
            forearm: Vector3::new(0.0, 0.8, 0.6).normalize(),
            scale: 1.0,
            lowest_y: 120.0,
            left: false,
            egocentric: false,
        }
    }

    /// The torso stands within the configured range behind the palm, the shoulder on it.
    #[test]
    fn the_body_stands_behind_the_hand() {
        let config = SceneConfig { body: 1.0, ..SceneConfig::REALISTIC };
        for i in 0..50 {
            let mut s = Surroundings::default();
            surroundings(&config, &mut Rng::stream(9, i), &hand(), &mut s);
            let Primitive::Ellipsoid { centre, radii, .. } = s.primitives[0] else {
                panic!("no torso first")
            };
            let front = centre.z - radii.z;
            assert!((700.0 + 150.0 - 1e-9..=700.0 + 600.0 + 1e-9).contains(&front), "{front}");
            assert!(s.shoulder.is_some());
        }
    }

    #[test]
    fn the_hand_alone_has_no_surroundings() {
        let mut s = Surroundings { shoulder: Some(Vector3::zeros()), ..Surroundings::default() };
        surroundings(&SceneConfig::HAND_ONLY, &mut Rng::stream(1, 0), &hand(), &mut s);
        assert!(s.primitives.is_empty() && s.shoulder.is_none() && s.second_hand_at.is_none());
        assert!(SceneConfig::HAND_ONLY.is_hand_only() && !SceneConfig::REALISTIC.is_hand_only());
    }

    #[test]
    fn bad_settings_are_refused() {
        assert!(
            SceneConfig { body: 1.5, ..SceneConfig::REALISTIC }
                .validate()
                .unwrap_err()
                .contains("scene.body")
        );
        let e =
            SceneConfig { body_behind_mm: [600.0, 150.0], ..SceneConfig::REALISTIC }.validate().unwrap_err();
        assert!(e.contains("body_behind_mm"), "{e}");
        assert!(SceneConfig::REALISTIC.validate().is_ok());
    }

    /// Within reach, the body's shoulder lies an upper arm's length from the elbow, or the torso
    /// is held at its least depth behind the palm; wherever the hand moves after the scene was
    /// drawn (a sequence), and whichever way its forearm points. Without reach nothing moves.
    #[test]
    fn the_body_stands_within_the_arms_reach() {
        let config = SceneConfig { body: 1.0, ..SceneConfig::REALISTIC };
        let (mut held, mut reached) = (0, 0);
        for i in 0..200 {
            let mut rng = Rng::stream(11, i);
            let mut s = Surroundings::default();
            surroundings(&config, &mut rng, &hand(), &mut s);
            let (Some(shoulder), Some((range, front_z))) = (s.shoulder, s.body.clone()) else {
                panic!("no body drawn")
            };
            assert_eq!(range, 0..3, "torso, neck and head");
            // The hand moved as in a sequence: elsewhere, its forearm turned.
            let moved = HandInView {
                palm: Vector3::new(
                    rng.uniform(-250.0, 250.0),
                    rng.uniform(-200.0, 200.0),
                    rng.uniform(550.0, 900.0),
                ),
                forearm: Vector3::new(
                    rng.uniform(-1.0, 1.0),
                    rng.uniform(-1.0, 1.0),
                    rng.uniform(-0.25, 1.0),
                )
                .normalize(),
                ..hand()
            };
            let moved = HandInView { wrist: moved.palm + Vector3::new(0.0, 80.0, 10.0), ..moved };
            let shift = body_shift(&config, &moved, &s);
            let front = front_z + shift.z;
            assert!(front >= moved.palm.z + MIN_BODY_BEHIND_MM - 1e-9, "{front} {:?}", moved.palm);
            let upper = (shoulder + shift - elbow(&moved)).norm();
            if (front - (moved.palm.z + MIN_BODY_BEHIND_MM)).abs() < 1e-9 {
                held += 1;
            } else {
                reached += 1;
                assert!((upper - UPPER_ARM_MM).abs() < 1e-6, "{upper}");
            }
            // Every surface of the body moves alike; the rest stays.
            let mut placed = Vec::new();
            s.place_into(shift, &mut placed);
            let (Primitive::Ellipsoid { centre: a, .. }, Primitive::Ellipsoid { centre: b, .. }) =
                (s.primitives[0], placed[0])
            else {
                panic!("no torso first")
            };
            assert!((b - a - shift).norm() < 1e-9);
            assert_eq!(placed[3..], s.primitives[3..]);
            let off = SceneConfig { reach: false, ..config };
            assert_eq!(body_shift(&off, &moved, &s), Vector3::zeros());
        }
        assert!(reached > 100 && held > 0, "{reached} reached, {held} held back");
    }

    /// A file that does not name `reach` reads it off (every run folder before it was added);
    /// the realistic scenes have it on, and their files say so; a hand alone is a hand alone
    /// either way.
    #[test]
    fn reach_is_off_unless_named() {
        let read: SceneConfig = toml::from_str("arm = true\nbody = 0.75").unwrap();
        assert!(!read.reach);
        let written = toml::to_string(&SceneConfig::REALISTIC).unwrap();
        assert!(written.contains("reach = true"), "{written}");
        assert_eq!(toml::from_str::<SceneConfig>(&written).unwrap(), SceneConfig::REALISTIC);
        assert!(SceneConfig { reach: true, ..SceneConfig::HAND_ONLY }.is_hand_only());
    }

    /// An egocentric arm reaching towards the camera is cut before it.
    #[test]
    fn an_egocentric_arm_stays_in_front_of_the_camera() {
        let h = HandInView {
            palm: Vector3::new(0.0, 0.0, 350.0),
            wrist: Vector3::new(0.0, 60.0, 300.0),
            forearm: Vector3::new(0.0, 0.5, -0.87).normalize(),
            egocentric: true,
            ..hand()
        };
        let mut out = Vec::new();
        arm(&h, None, &mut out);
        let Primitive::RoundCone { b, .. } = out[0] else { panic!() };
        assert!(b.z >= NEAREST_MM * 0.5 - 1e-9, "{b:?}");
    }
}
