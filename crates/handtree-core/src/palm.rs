//! The palm viewpoint of the paper (section 3.1): the rotation, as a unit quaternion, from a
//! reference palm (a template of the palm joints, centred) to an observed palm, and back:
//! rotating the template by a quaternion gives palm joints (the paper's method 7).

use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};

use crate::joint_layout::JointLayout;
use crate::skeleton::{JOINT_COUNT, Joints};

/// Palm joints of one hand (a layout's `HandLayout::palm` joints, in that order), mm.
pub type Palm = Vec<[f64; 3]>;

/// The palm joints of a canonical hand (`Skeleton::PALM`).
pub fn palm_of(joints: &[[f64; 3]; JOINT_COUNT]) -> Palm {
    JointLayout::Canonical21.hand().palm_of(joints)
}

/// The crop centre of a canonical hand when its labels are known: the centroid of its palm
/// joints (see `HandLayout::palm_centre`, which every layout shares).
pub fn palm_centre(joints: &Joints) -> [f64; 3] {
    JointLayout::Canonical21.hand().palm_centre(joints)
}

/// A centred reference palm (mm), in the frame of the labels it was built from.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PalmTemplate {
    /// The palm joints relative to their centroid.
    pub points: Palm,
}

fn centred(p: &[[f64; 3]]) -> Vec<Vector3<f64>> {
    let c = p.iter().map(|q| Vector3::from(*q)).sum::<Vector3<f64>>() / p.len() as f64;
    p.iter().map(|&q| Vector3::from(q) - c).collect()
}

/// The rotation R minimising sum |R a_i - b_i|^2 over centred point sets (Kabsch).
fn kabsch(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> Rotation3<f64> {
    let h: Matrix3<f64> = a.iter().zip(b).map(|(x, y)| y * x.transpose()).sum();
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u.expect("requested"), svd.v_t.expect("requested"));
    let d = (u * vt).determinant().signum();
    let fix = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d));
    Rotation3::from_matrix_unchecked(u * fix * vt)
}

impl PalmTemplate {
    /// The generalised Procrustes mean (rotations only) of `palms` (each with the same number
    /// of joints): the first palm is the initial reference, every palm is rotated onto the
    /// current mean, the mean is recomputed. Panics on an empty slice (a programming error).
    pub fn mean_of(palms: &[Palm]) -> Self {
        assert!(!palms.is_empty(), "a template needs palms");
        let n = palms[0].len();
        let mut mean = centred(&palms[0]);
        for _ in 0..4 {
            let mut acc = vec![Vector3::zeros(); n];
            for p in palms {
                let c = centred(p);
                let r = kabsch(&c, &mean);
                for k in 0..n {
                    acc[k] += r * c[k];
                }
            }
            mean = acc.into_iter().map(|v| v / palms.len() as f64).collect();
        }
        Self { points: mean.iter().map(|v| [v.x, v.y, v.z]).collect() }
    }

    /// The unit quaternion (w, x, y, z), w >= 0, of the rotation from this template to `palm`
    /// (the same joints, camera mm).
    pub fn quaternion_to(&self, palm: &[[f64; 3]]) -> [f64; 4] {
        let t: Vec<Vector3<f64>> = self.points.iter().map(|&p| Vector3::from(p)).collect();
        let r = kabsch(&t, &centred(palm));
        let q = UnitQuaternion::from_rotation_matrix(&r);
        let s = if q.w < 0.0 { -1.0 } else { 1.0 };
        [s * q.w, s * q.i, s * q.j, s * q.k]
    }

    /// The template rotated by quaternion `q` (w, x, y, z; normalised here) and moved to
    /// `centroid`: palm joints from a viewpoint.
    pub fn posed(&self, q: [f64; 4], centroid: [f64; 3]) -> Palm {
        let q = UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]));
        let c = Vector3::from(centroid);
        self.points
            .iter()
            .map(|&p| {
                let v = q * Vector3::from(p) + c;
                [v.x, v.y, v.z]
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn template() -> PalmTemplate {
        PalmTemplate::mean_of(&[vec![
            [0.0, 0.0, 0.0],
            [24.0, 22.0, 8.0],
            [26.0, 82.0, 0.0],
            [-27.0, 70.0, 0.0],
        ]])
    }

    #[test]
    fn quaternion_round_trips_a_rotated_palm() {
        let t = template();
        let r = UnitQuaternion::from_euler_angles(0.4, -1.1, 2.5);
        let shift = Vector3::new(10.0, -30.0, 700.0);
        let observed: Palm = t
            .points
            .iter()
            .map(|&p| {
                let v = r * Vector3::from(p) + shift;
                [v.x, v.y, v.z]
            })
            .collect();
        let q = t.quaternion_to(&observed);
        assert!(q[0] >= 0.0);
        let back = t.posed(q, [shift.x, shift.y, shift.z]);
        for (a, b) in back.iter().zip(&observed) {
            for k in 0..3 {
                assert!((a[k] - b[k]).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn mean_of_rotated_copies_is_the_shape() {
        let t = template();
        let palms: Vec<Palm> = (0..5)
            .map(|i| {
                let r = UnitQuaternion::from_euler_angles(0.3 * i as f64, 0.2, -0.1 * i as f64);
                t.points
                    .iter()
                    .map(|&p| {
                        let v = r * Vector3::from(p);
                        [v.x, v.y, v.z + 500.0]
                    })
                    .collect()
            })
            .collect();
        let m = PalmTemplate::mean_of(&palms);
        // Same shape: pairwise distances agree.
        for i in 0..4 {
            for j in 0..4 {
                let d = |p: &Palm| (Vector3::from(p[i]) - Vector3::from(p[j])).norm();
                assert!((d(&m.points) - d(&t.points)).abs() < 1e-9);
            }
        }
        assert_eq!(m.quaternion_to(&palms[0]).len(), 4);
    }
}
