//! The kinematic hand of the synthetic renderer: an adult right hand on the canonical 21-joint
//! skeleton, with joint-angle limits per degree of freedom, per-sample palm and finger scales,
//! and the tapered capsules and palm volume that give it flesh.
//!
//! Hand frame (design.md): origin at the wrist, x towards the thumb, y towards the middle finger,
//! z = x × y out of the palm; flexion curls fingers towards +z. Lengths in mm, angles in radians.

use handtree_core::{Finger, JOINT_COUNT};
use nalgebra::{Matrix3, Rotation3, Vector3};

use super::render::Primitive;

/// Degrees of freedom of a pose: thumb (CMC flexion, CMC palmar abduction, CMC opposition,
/// MCP flexion, IP flexion), then index, middle, ring, pinky (MCP flexion, MCP abduction, PIP
/// flexion, DIP flexion).
pub const DOF: usize = 21;

/// The range of one degree of freedom (degrees).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DofLimit {
    /// Name, e.g. `index_pip_flex`.
    pub name: &'static str,
    /// Lower limit (degrees).
    pub min_deg: f64,
    /// Upper limit (degrees).
    pub max_deg: f64,
}

const fn lim(name: &'static str, min_deg: f64, max_deg: f64) -> DofLimit {
    DofLimit { name, min_deg, max_deg }
}

/// Joint-angle limits of an adult hand (active range of motion, degrees). Abduction is positive
/// towards the little finger.
pub const LIMITS: [DofLimit; DOF] = [
    lim("thumb_cmc_flex", -15.0, 40.0),
    lim("thumb_cmc_abd", 0.0, 60.0),
    lim("thumb_cmc_opp", 0.0, 60.0),
    lim("thumb_mcp_flex", -10.0, 60.0),
    lim("thumb_ip_flex", -15.0, 80.0),
    lim("index_mcp_flex", -20.0, 90.0),
    lim("index_mcp_abd", -20.0, 15.0),
    lim("index_pip_flex", 0.0, 105.0),
    lim("index_dip_flex", -5.0, 80.0),
    lim("middle_mcp_flex", -20.0, 90.0),
    lim("middle_mcp_abd", -15.0, 15.0),
    lim("middle_pip_flex", 0.0, 105.0),
    lim("middle_dip_flex", -5.0, 80.0),
    lim("ring_mcp_flex", -20.0, 90.0),
    lim("ring_mcp_abd", -15.0, 15.0),
    lim("ring_pip_flex", 0.0, 105.0),
    lim("ring_dip_flex", -5.0, 80.0),
    lim("pinky_mcp_flex", -20.0, 90.0),
    lim("pinky_mcp_abd", -15.0, 25.0),
    lim("pinky_pip_flex", 0.0, 105.0),
    lim("pinky_dip_flex", -5.0, 80.0),
];

/// The first DOF index of a finger.
pub fn dof_start(finger: Finger) -> usize {
    match finger {
        Finger::Thumb => 0,
        f => 5 + 4 * (f as usize - 1),
    }
}

/// A pose: one angle per degree of freedom (radians), see [`LIMITS`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandPose {
    /// Angles (radians).
    pub angles: [f64; DOF],
}

impl HandPose {
    /// A pose from angles in degrees.
    pub fn from_degrees(deg: [f64; DOF]) -> Self {
        Self { angles: deg.map(f64::to_radians) }
    }

    /// Clamps every angle into its limits.
    pub fn clamped(mut self) -> Self {
        for (a, l) in self.angles.iter_mut().zip(&LIMITS) {
            *a = a.clamp(l.min_deg.to_radians(), l.max_deg.to_radians());
        }
        self
    }

    /// Whether every angle is within its limits (to 1e-9 rad).
    pub fn within_limits(&self) -> bool {
        self.angles
            .iter()
            .zip(&LIMITS)
            .all(|(a, l)| *a >= l.min_deg.to_radians() - 1e-9 && *a <= l.max_deg.to_radians() + 1e-9)
    }
}

/// Per-sample body proportions: multipliers of the nominal adult hand.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandShape {
    /// Scales the palm: wrist-to-MCP offsets and the palm volume.
    pub palm: f64,
    /// Scales each finger's bone lengths (thumb, index, middle, ring, pinky).
    pub fingers: [f64; 5],
    /// Scales every radius (finger and palm thickness).
    pub thickness: f64,
    /// Wrist flexion and deviation (radians): where the forearm stub points.
    pub wrist: [f64; 2],
}

impl Default for HandShape {
    fn default() -> Self {
        Self { palm: 1.0, fingers: [1.0; 5], thickness: 1.0, wrist: [0.0; 2] }
    }
}

/// Nominal root positions (mm, hand frame): thumb CMC, index/middle/ring/pinky MCPs.
const ROOTS: [[f64; 3]; 5] =
    [[24.0, 22.0, 8.0], [26.0, 82.0, 0.0], [7.0, 86.0, 0.0], [-11.0, 80.0, 0.0], [-27.0, 70.0, 0.0]];
/// Nominal bone lengths root-to-tip (mm): thumb metacarpal, proximal, distal; others proximal,
/// middle, distal phalanx.
pub const BONES: [[f64; 3]; 5] =
    [[46.0, 32.0, 28.0], [41.0, 24.0, 21.0], [46.0, 28.0, 23.0], [43.0, 27.0, 23.0], [34.0, 20.0, 20.0]];
/// Nominal flesh radii at the four joints of each finger, root to tip (mm).
const RADII: [[f64; 4]; 5] = [
    [13.0, 10.5, 9.0, 8.0],
    [10.0, 8.5, 7.5, 6.5],
    [10.5, 9.0, 8.0, 7.0],
    [10.0, 8.5, 7.5, 6.5],
    [9.0, 7.5, 6.5, 6.0],
];
/// Rest splay of the four fingers about z (degrees, positive towards the little finger).
const SPLAY_DEG: [f64; 4] = [-6.0, 0.0, 6.0, 12.0];
/// Rest direction of the thumb in the palm plane (degrees from y, towards x).
const THUMB_REST_DEG: f64 = 40.0;

/// Bone lengths of a shaped hand (mm), as [`BONES`].
pub fn bone_lengths(shape: &HandShape) -> [[f64; 3]; 5] {
    let mut out = BONES;
    for (f, bones) in out.iter_mut().enumerate() {
        bones.iter_mut().for_each(|b| *b *= shape.fingers[f]);
    }
    out
}

/// The 21 joints of a posed, shaped hand in the hand frame (mm).
pub fn joints(shape: &HandShape, pose: &HandPose) -> [Vector3<f64>; JOINT_COUNT] {
    let mut out = [Vector3::zeros(); JOINT_COUNT];
    let lengths = bone_lengths(shape);
    for finger in Finger::ALL {
        let f = finger as usize;
        let a = &pose.angles[dof_start(finger)..];
        let root = Vector3::from(ROOTS[f]) * shape.palm;
        // The frame of the first bone; later bones flex about its local x axis.
        let mut frame = match finger {
            Finger::Thumb => {
                let twist = -(30f64.to_radians() + a[2]);
                rz(-THUMB_REST_DEG.to_radians() + a[0]) * rx(a[1]) * ry(twist)
            }
            _ => rz(SPLAY_DEG[f - 1].to_radians() + a[1]) * rx(a[0]),
        };
        let flex = match finger {
            Finger::Thumb => [a[3], a[4]],
            _ => [a[2], a[3]],
        };
        let chain = finger.chain();
        out[chain[0]] = root;
        let mut p = root;
        for k in 0..3 {
            if k > 0 {
                frame *= rx(flex[k - 1]);
            }
            p += frame * Vector3::new(0.0, lengths[f][k], 0.0);
            out[chain[k + 1]] = p;
        }
    }
    out
}

fn rx(a: f64) -> Matrix3<f64> {
    *Rotation3::from_axis_angle(&Vector3::x_axis(), a).matrix()
}
fn ry(a: f64) -> Matrix3<f64> {
    *Rotation3::from_axis_angle(&Vector3::y_axis(), a).matrix()
}
fn rz(a: f64) -> Matrix3<f64> {
    *Rotation3::from_axis_angle(&Vector3::z_axis(), a).matrix()
}

/// The hand's flesh in the hand frame: a tapered capsule per bone, the palm (a flattened
/// ellipsoid closed by metacarpal, knuckle, thenar and wrist capsules) and, with `forearm`, a
/// forearm stub. `out` is cleared and refilled (no allocation once it has grown).
pub fn flesh(
    shape: &HandShape,
    joints: &[Vector3<f64>; JOINT_COUNT],
    forearm: bool,
    out: &mut Vec<Primitive>,
) {
    out.clear();
    let t = shape.thickness;
    let s = shape.palm;
    let cone =
        |a: Vector3<f64>, b: Vector3<f64>, ra: f64, rb: f64| Primitive::round_cone(a, b, ra * t, rb * t);
    for finger in Finger::ALL {
        let c = finger.chain();
        let r = RADII[finger as usize];
        for k in 0..3 {
            out.push(cone(joints[c[k]], joints[c[k + 1]], r[k], r[k + 1]));
        }
    }
    let v = |x: f64, y: f64, z: f64| Vector3::new(x, y, z) * s;
    // Palm body: semi-axes across, along and through the palm.
    out.push(Primitive::ellipsoid(
        v(0.0, 44.0, 1.0),
        Matrix3::identity(),
        Vector3::new(37.0 * s, 42.0 * s, 13.0 * t),
    ));
    // Metacarpals from the carpus to each MCP, and the knuckle line.
    for finger in [Finger::Index, Finger::Middle, Finger::Ring, Finger::Pinky] {
        let mcp = joints[finger.chain()[0]];
        let base = Vector3::new(mcp.x * 0.55, 14.0 * s, 0.0);
        out.push(cone(base, mcp, 12.0, RADII[finger as usize][0] + 1.0));
    }
    out.push(cone(joints[Finger::Index.chain()[0]], joints[Finger::Pinky.chain()[0]], 10.5, 9.5));
    // Thenar eminence, from the carpus to the thumb's MCP.
    out.push(cone(v(12.0, 14.0, 3.0), joints[Finger::Thumb.chain()[1]], 15.0, 10.5));
    // Wrist and forearm stub, bent by the wrist angles.
    out.push(cone(v(-12.0, 2.0, 0.0), v(12.0, 2.0, 0.0), 15.0, 15.0));
    // The forearm is long enough that its end stays outside a 300 mm cube around the palm
    // (a scene with the whole arm draws it instead: `scene::arm`).
    if forearm {
        out.push(cone(Vector3::zeros(), forearm_direction(shape) * 220.0 * s, 24.0, 29.0));
    }
}

/// The hand frame's mirror for a left hand (x, towards the thumb, negated; identity for a right
/// hand): the left hand is the right hand model seen in a mirror, its labels unchanged.
pub fn mirror(left: bool) -> Matrix3<f64> {
    Matrix3::from_diagonal(&Vector3::new(if left { -1.0 } else { 1.0 }, 1.0, 1.0))
}

/// The palm centre in the hand frame (mm): where a placement puts the hand.
pub fn palm_centre(shape: &HandShape) -> Vector3<f64> {
    Vector3::new(0.0, 44.0, 0.0) * shape.palm
}

/// The unit direction of the forearm from the wrist (hand frame), bent by the wrist angles.
pub fn forearm_direction(shape: &HandShape) -> Vector3<f64> {
    rz(shape.wrist[1]) * rx(shape.wrist[0]) * Vector3::new(0.0, -1.0, 0.0)
}

/// The flesh radius around each joint (mm), for visibility: a joint is seen when the surface at
/// its pixel is no more than this (plus a tolerance) in front of it.
pub fn joint_radius(shape: &HandShape, joint: usize) -> f64 {
    match handtree_core::Skeleton::finger_of(joint) {
        None => 15.0 * shape.thickness,
        Some(f) => RADII[f as usize][(joint - 1) % 4] * shape.thickness,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use handtree_core::Skeleton;

    #[test]
    fn rest_pose_is_an_open_flat_hand() {
        let j = joints(&HandShape::default(), &HandPose { angles: [0.0; DOF] });
        assert_eq!(j[Skeleton::WRIST], Vector3::zeros());
        for f in [Finger::Index, Finger::Middle, Finger::Ring, Finger::Pinky] {
            let c = f.chain();
            // Straight fingers pointing up (+y), in the palm plane.
            assert!(j[c[3]].y > j[c[0]].y + 70.0, "{f:?}");
            assert!(c.iter().all(|&k| j[k].z.abs() < 1e-9));
        }
        // The middle fingertip is about 19 cm from the wrist (an adult hand's length).
        let tip = j[Finger::Middle.chain()[3]].norm();
        assert!((180.0..200.0).contains(&tip), "{tip}");
        // The thumb points towards +x.
        assert!(j[Finger::Thumb.chain()[3]].x > 40.0);
    }

    #[test]
    fn flexion_curls_towards_the_palm_side() {
        let mut deg = [0.0; DOF];
        deg[dof_start(Finger::Index)] = 90.0; // MCP flexion
        let j = joints(&HandShape::default(), &HandPose::from_degrees(deg));
        let c = Finger::Index.chain();
        assert!(j[c[1]].z > 30.0, "{:?}", j[c[1]]);
        assert!((j[c[1]].y - j[c[0]].y).abs() < 1.0);
    }

    #[test]
    fn bones_keep_their_lengths_under_any_pose() {
        let shape = HandShape { fingers: [0.9, 1.1, 1.0, 0.95, 1.05], ..Default::default() };
        let mut deg = [0.0; DOF];
        for (i, l) in LIMITS.iter().enumerate() {
            deg[i] = 0.7 * l.max_deg + 0.3 * l.min_deg;
        }
        let j = joints(&shape, &HandPose::from_degrees(deg));
        let lengths = bone_lengths(&shape);
        for f in Finger::ALL {
            let c = f.chain();
            for k in 0..3 {
                let l = (j[c[k + 1]] - j[c[k]]).norm();
                assert!((l - lengths[f as usize][k]).abs() < 1e-9);
            }
        }
    }
}
