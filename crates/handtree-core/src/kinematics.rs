//! The hand frame (design.md: origin at the wrist, x towards the thumb, y towards the middle
//! finger, z normal to the palm) and the hand's kinematic parameters from ground-truth joints:
//! root positions in the hand frame, and per bone its length and its direction in its parent
//! bone's frame. Joints are rebuilt from the parameters exactly, so the paper's non-rigid
//! augmentation can stretch the palm, scale fingers and bend joints and get consistent joints.

use nalgebra::{Matrix3, Rotation3, Unit, Vector3};

use crate::skeleton::{Finger, JOINT_COUNT, Joints, Skeleton};

fn v(p: [f64; 3]) -> Vector3<f64> {
    Vector3::new(p[0], p[1], p[2])
}

/// The hand frame in camera coordinates: origin and the axes as columns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandFrame {
    /// The wrist (mm).
    pub origin: Vector3<f64>,
    /// Columns x (towards the thumb), y (towards the middle finger), z (palm normal).
    pub axes: Matrix3<f64>,
}

impl HandFrame {
    /// The frame of a canonical hand: y from the wrist to the middle MCP; x from the little
    /// finger's MCP towards the index MCP (the thumb side), made orthogonal to y; z = x × y.
    pub fn of(j: &Joints) -> Self {
        let origin = v(j[Skeleton::WRIST]);
        let y = (v(j[Finger::Middle.chain()[0]]) - origin).normalize();
        let across = v(j[Finger::Index.chain()[0]]) - v(j[Finger::Pinky.chain()[0]]);
        let x = (across - y * across.dot(&y)).normalize();
        let z = x.cross(&y);
        Self { origin, axes: Matrix3::from_columns(&[x, y, z]) }
    }

    /// A camera point in hand coordinates.
    pub fn to_hand(&self, p: Vector3<f64>) -> Vector3<f64> {
        self.axes.transpose() * (p - self.origin)
    }

    /// A hand-frame point in camera coordinates.
    pub fn to_camera(&self, p: Vector3<f64>) -> Vector3<f64> {
        self.axes * p + self.origin
    }
}

/// The minimal rotation taking unit vector `a` onto unit vector `b`.
fn rotation_between(a: &Vector3<f64>, b: &Vector3<f64>) -> Matrix3<f64> {
    match Rotation3::rotation_between(a, b) {
        Some(r) => *r.matrix(),
        None => {
            // Opposite vectors: half a turn about any axis perpendicular to a.
            let axis = a
                .cross(&Vector3::x())
                .try_normalize(1e-9)
                .unwrap_or_else(|| a.cross(&Vector3::y()).normalize());
            *Rotation3::from_axis_angle(&Unit::new_unchecked(axis), std::f64::consts::PI).matrix()
        }
    }
}

/// A bone: its length (mm) and its unit direction in its parent's frame (the hand frame for a
/// finger's first bone; the previous bone's frame, whose y axis is that bone, otherwise).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bone {
    /// Length (mm).
    pub length: f64,
    /// Unit direction in the parent frame.
    pub direction: Vector3<f64>,
}

/// The kinematic parameters of a hand.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kinematics {
    /// The hand frame.
    pub frame: HandFrame,
    /// Each finger's root (thumb CMC, MCPs) in the hand frame (mm).
    pub roots: [Vector3<f64>; 5],
    /// Each finger's three bones, root to tip.
    pub bones: [[Bone; 3]; 5],
}

impl Kinematics {
    /// The parameters of a canonical hand.
    pub fn of(j: &Joints) -> Self {
        let frame = HandFrame::of(j);
        let mut roots = [Vector3::zeros(); 5];
        let mut bones = [[Bone { length: 0.0, direction: Vector3::y() }; 3]; 5];
        for f in Finger::ALL {
            let c = f.chain();
            roots[f as usize] = frame.to_hand(v(j[c[0]]));
            let mut parent = frame.axes;
            for k in 0..3 {
                let d = v(j[c[k + 1]]) - v(j[c[k]]);
                let length = d.norm();
                let dir = d / length.max(1e-12);
                bones[f as usize][k] = Bone { length, direction: parent.transpose() * dir };
                parent = rotation_between(&parent.column(1).into_owned(), &dir) * parent;
            }
        }
        Self { frame, roots, bones }
    }

    /// The joints these parameters describe (the inverse of [`Kinematics::of`]).
    pub fn joints(&self) -> Joints {
        let mut j = [[0.0; 3]; JOINT_COUNT];
        let o = self.frame.origin;
        j[Skeleton::WRIST] = [o.x, o.y, o.z];
        for f in Finger::ALL {
            let c = f.chain();
            let mut p = self.frame.to_camera(self.roots[f as usize]);
            j[c[0]] = [p.x, p.y, p.z];
            let mut parent = self.frame.axes;
            for (k, bone) in self.bones[f as usize].iter().enumerate() {
                let dir = parent * bone.direction;
                p += dir * bone.length;
                j[c[k + 1]] = [p.x, p.y, p.z];
                parent = rotation_between(&parent.column(1).into_owned(), &dir) * parent;
            }
        }
        j
    }

    /// Stretches the palm along hand axis `axis` (0 = x, 1 = y) by `factor`: the roots move,
    /// the fingers with them.
    pub fn stretch_palm(&mut self, axis: usize, factor: f64) {
        for r in &mut self.roots {
            r[axis] *= factor;
        }
    }

    /// Scales one finger's bone lengths.
    pub fn scale_finger(&mut self, finger: Finger, factor: f64) {
        for b in &mut self.bones[finger as usize] {
            b.length *= factor;
        }
    }

    /// Bends one bone by `flexion` about its parent frame's x axis and `abduction` about its z
    /// axis (radians); the bones beyond it follow rigidly.
    pub fn bend(&mut self, finger: Finger, bone: usize, flexion: f64, abduction: f64) {
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), abduction)
            * Rotation3::from_axis_angle(&Vector3::x_axis(), flexion);
        let b = &mut self.bones[finger as usize][bone];
        b.direction = (r * b.direction).normalize();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hand() -> Joints {
        // A bent, rotated, non-planar hand.
        let mut j = [[0.0; 3]; JOINT_COUNT];
        let r = Rotation3::from_euler_angles(0.3, -0.5, 1.2);
        let t = Vector3::new(-30.0, 20.0, 650.0);
        let local: [[f64; 3]; JOINT_COUNT] = [
            [0.0, 0.0, 0.0],
            [24.0, 22.0, 8.0],
            [45.0, 50.0, 20.0],
            [55.0, 75.0, 30.0],
            [58.0, 98.0, 35.0],
            [26.0, 82.0, 0.0],
            [28.0, 120.0, 8.0],
            [29.0, 140.0, 20.0],
            [29.0, 155.0, 34.0],
            [7.0, 86.0, 0.0],
            [7.0, 130.0, 3.0],
            [6.0, 158.0, 5.0],
            [6.0, 180.0, 4.0],
            [-11.0, 80.0, 0.0],
            [-14.0, 120.0, 15.0],
            [-15.0, 135.0, 38.0],
            [-14.0, 128.0, 58.0],
            [-27.0, 70.0, 0.0],
            [-33.0, 100.0, 10.0],
            [-36.0, 115.0, 22.0],
            [-37.0, 128.0, 34.0],
        ];
        for (k, p) in local.iter().enumerate() {
            let q = r * v(*p) + t;
            j[k] = [q.x, q.y, q.z];
        }
        j
    }

    #[test]
    fn parameters_round_trip_exactly() {
        let j = hand();
        let back = Kinematics::of(&j).joints();
        for (a, b) in j.iter().zip(&back) {
            for k in 0..3 {
                assert!((a[k] - b[k]).abs() < 1e-9, "{a:?} vs {b:?}");
            }
        }
    }

    #[test]
    fn frame_axes_point_where_they_should() {
        let j = hand();
        let f = HandFrame::of(&j);
        let middle = f.to_hand(v(j[Finger::Middle.chain()[0]]));
        assert!(middle.x.abs() < 1e-9 && middle.y > 0.0 && middle.z.abs() < 1e-9);
        assert!(f.to_hand(v(j[Finger::Thumb.chain()[3]])).x > 0.0, "x points towards the thumb");
        assert!((f.axes.determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn deformations_change_what_they_say_and_nothing_else() {
        let j = hand();
        let mut k = Kinematics::of(&j);
        k.scale_finger(Finger::Ring, 0.9);
        k.stretch_palm(1, 1.05);
        let out = k.joints();
        let len = |j: &Joints, a: usize, b: usize| (v(j[a]) - v(j[b])).norm();
        for (a, b) in Skeleton::bones() {
            let (before, after) = (len(&j, a, b), len(&out, a, b));
            match Skeleton::finger_of(b) {
                _ if a == Skeleton::WRIST => {}
                Some(Finger::Ring) => assert!((after / before - 0.9).abs() < 1e-9),
                _ => assert!((after - before).abs() < 1e-9, "bone {a}-{b}"),
            }
        }
        // Bending the index finger's middle bone moves its DIP and tip only, by the bend.
        let mut bent = k;
        bent.bend(Finger::Index, 1, 0.1, 0.0);
        let out2 = bent.joints();
        let c = Finger::Index.chain();
        for i in 0..JOINT_COUNT {
            let moved = (v(out2[i]) - v(out[i])).norm();
            if i == c[2] || i == c[3] {
                assert!(moved > 1.0, "joint {i} did not move");
            } else {
                assert!(moved < 1e-9, "joint {i} moved by {moved}");
            }
        }
        let angle = |j: &Joints| (v(j[c[2]]) - v(j[c[1]])).angle(&(v(j[c[1]]) - v(j[c[0]])));
        assert!(((angle(&out2) - angle(&out)).abs() - 0.1).abs() < 0.05);
    }
}
