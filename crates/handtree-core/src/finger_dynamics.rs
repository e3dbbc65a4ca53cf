//! The hand-dynamics constraint of the paper (section 3.2, Algorithm 1, reconstructed from its
//! text in design.md): each non-thumb finger's ground truth is classified as collinear, coplanar,
//! coplanar with one degenerate bend, or free, and the prediction is penalised by hinges on
//! cosines against the ground-truth axis e_G. States and axes are computed once per sample.
//!
//! A finger's joints are A (MCP, root) .. D (tip), in mm.

use crate::skeleton::Finger;

/// A finger's ground-truth state (the cases of Algorithm 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FingerState {
    /// Case 1: |AB| + |BC| + |CD| < 1.01 |AD|; e_G is the finger's direction AD.
    Collinear,
    /// Case 2: coplanar, both bends well defined; e_G is the finger plane's normal.
    Coplanar,
    /// Case 3: coplanar, but A, B, C (or A, C, D) nearly collinear; only the other cross product
    /// is constrained, against its own normal.
    CoplanarDegenerate,
    /// Case 4: not coplanar; no dynamics loss.
    Free,
}

impl FingerState {
    /// A small integer code (0..4, the paper's case number minus one), for tensors.
    pub fn code(self) -> u8 {
        self as u8
    }
}

/// Thresholds of the dynamics loss.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DynamicsParams {
    /// Hinge threshold on cosines (rho): cos 20 degrees. The paper does not give it; 20 degrees
    /// keeps every ground-truth finger that passes the 1 % collinearity test at zero loss.
    pub rho: f64,
    /// Weight of the length term of collinear fingers (the paper's mu).
    pub mu: f64,
    /// Collinearity tolerance kappa as a fraction of |AD| (the paper: 0.01).
    pub collinear_tol: f64,
    /// Two bend normals within this angle (degrees) count as one plane.
    pub coplanar_deg: f64,
    /// A bend whose cross product is below sin(this angle) of its bone lengths is degenerate.
    pub degenerate_deg: f64,
}

impl Default for DynamicsParams {
    fn default() -> Self {
        Self {
            rho: 20f64.to_radians().cos(),
            mu: 0.0005,
            collinear_tol: 0.01,
            coplanar_deg: 20.0,
            degenerate_deg: 5.0,
        }
    }
}

/// The ground-truth state of one finger and its axis e_G (unit vector; zero when free).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FingerDynamics {
    /// The case.
    pub state: FingerState,
    /// e_G: the direction (collinear) or the plane normal (coplanar).
    pub axis: [f64; 3],
    /// Whether the bend A, B, C (cross product AB x BC) is constrained.
    pub first_bend: bool,
    /// Whether the bend A, C, D (cross product AC x CD) is constrained.
    pub second_bend: bool,
}

impl FingerDynamics {
    /// A finger without constraints (case 4; also every finger of a layout without four-joint
    /// fingers, where L_dyn does not apply).
    pub const FREE: FingerDynamics =
        FingerDynamics { state: FingerState::Free, axis: [0.0; 3], first_bend: false, second_bend: false };
}

type V = [f64; 3];

fn sub(a: V, b: V) -> V {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: V, b: V) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: V, b: V) -> V {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
fn norm(a: V) -> f64 {
    dot(a, a).sqrt()
}
fn unit(a: V) -> V {
    let n = norm(a).max(1e-12);
    [a[0] / n, a[1] / n, a[2] / n]
}
fn cosine(a: V, b: V) -> f64 {
    dot(a, b) / (norm(a) * norm(b)).max(1e-12)
}

/// Classifies a ground-truth finger (joints A..D, mm).
pub fn finger_dynamics([a, b, c, d]: [V; 4], p: &DynamicsParams) -> FingerDynamics {
    let (ab, bc, cd, ad, ac) = (sub(b, a), sub(c, b), sub(d, c), sub(d, a), sub(c, a));
    let free = FingerDynamics::FREE;
    if norm(ad) < 1e-9 {
        return free;
    }
    if norm(ab) + norm(bc) + norm(cd) < (1.0 + p.collinear_tol) * norm(ad) {
        return FingerDynamics {
            state: FingerState::Collinear,
            axis: unit(ad),
            first_bend: false,
            second_bend: false,
        };
    }
    let sin_min = p.degenerate_deg.to_radians().sin();
    let (n1, n2) = (cross(ab, bc), cross(ac, cd));
    let ok1 = norm(n1) >= sin_min * norm(ab) * norm(bc);
    let ok2 = norm(n2) >= sin_min * norm(ac) * norm(cd);
    match (ok1, ok2) {
        (true, true) if cosine(n1, n2) >= p.coplanar_deg.to_radians().cos() => {
            let (u1, u2) = (unit(n1), unit(n2));
            let axis = unit([u1[0] + u2[0], u1[1] + u2[1], u1[2] + u2[2]]);
            FingerDynamics { state: FingerState::Coplanar, axis, first_bend: true, second_bend: true }
        }
        (true, false) => FingerDynamics {
            state: FingerState::CoplanarDegenerate,
            axis: unit(n1),
            first_bend: true,
            second_bend: false,
        },
        (false, true) => FingerDynamics {
            state: FingerState::CoplanarDegenerate,
            axis: unit(n2),
            first_bend: false,
            second_bend: true,
        },
        _ => free,
    }
}

/// The dynamics loss of one predicted finger (joints A..D, mm) against its ground-truth state:
/// the reference implementation (f64) that the training loss is checked against.
pub fn finger_loss([a, b, c, d]: [V; 4], g: &FingerDynamics, p: &DynamicsParams) -> f64 {
    let hinge = |x: f64| (p.rho - x).max(0.0);
    match g.state {
        FingerState::Free => 0.0,
        FingerState::Collinear => {
            let (ab, ac, ad) = (sub(b, a), sub(c, a), sub(d, a));
            let length = norm(ab) + norm(sub(c, b)) + norm(sub(d, c)) - (1.0 + p.collinear_tol) * norm(ad);
            hinge(cosine(ab, g.axis))
                + hinge(cosine(ac, g.axis))
                + hinge(cosine(ad, g.axis))
                + p.mu * length.max(0.0)
        }
        FingerState::Coplanar | FingerState::CoplanarDegenerate => {
            let mut l = 0.0;
            if g.first_bend {
                l += hinge(cosine(cross(sub(b, a), sub(c, b)), g.axis));
            }
            if g.second_bend {
                l += hinge(cosine(cross(sub(c, a), sub(d, c)), g.axis));
            }
            l
        }
    }
}

/// The four non-thumb fingers, in the order of the dynamics targets.
pub const DYNAMICS_FINGERS: [Finger; 4] = [Finger::Index, Finger::Middle, Finger::Ring, Finger::Pinky];

/// The ground-truth dynamics of a hand's four non-thumb fingers: `chains` are their
/// (MCP, PIP, DIP, tip) joints in the labels' layout (`HandLayout::dynamics`).
pub fn hand_dynamics(
    joints: &[[f64; 3]],
    chains: &[[usize; 4]; 4],
    p: &DynamicsParams,
) -> [FingerDynamics; 4] {
    chains.map(|c| finger_dynamics(c.map(|j| joints[j]), p))
}

/// L_dyn of a predicted hand (reference implementation), `chains` as in [`hand_dynamics`].
pub fn hand_loss(
    pred: &[[f64; 3]],
    chains: &[[usize; 4]; 4],
    gt: &[FingerDynamics; 4],
    p: &DynamicsParams,
) -> f64 {
    chains.iter().zip(gt).map(|(c, g)| finger_loss(c.map(|j| pred[j]), g, p)).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: DynamicsParams = DynamicsParams {
        rho: 0.9396926207859084,
        mu: 0.0005,
        collinear_tol: 0.01,
        coplanar_deg: 20.0,
        degenerate_deg: 5.0,
    };

    #[test]
    fn classifies_every_state() {
        let straight = [[0.0, 0.0, 0.0], [0.0, 40.0, 0.0], [0.0, 65.0, 0.0], [0.0, 85.0, 0.0]];
        assert_eq!(finger_dynamics(straight, &P).state, FingerState::Collinear);
        let bent = [[0.0, 0.0, 0.0], [0.0, 40.0, 0.0], [0.0, 55.0, 20.0], [0.0, 50.0, 38.0]];
        let g = finger_dynamics(bent, &P);
        assert_eq!(g.state, FingerState::Coplanar);
        assert!((g.axis[0].abs() - 1.0).abs() < 1e-9, "the plane x = 0 has normal ±x: {:?}", g.axis);
        // MCP and PIP straight, only the DIP bent: A, B, C collinear.
        let dip_only = [[0.0, 0.0, 0.0], [0.0, 40.0, 0.0], [0.0, 65.0, 0.0], [0.0, 75.0, 18.0]];
        let g = finger_dynamics(dip_only, &P);
        assert_eq!((g.state, g.first_bend, g.second_bend), (FingerState::CoplanarDegenerate, false, true));
        let twisted = [[0.0, 0.0, 0.0], [0.0, 40.0, 0.0], [0.0, 55.0, 20.0], [25.0, 60.0, 30.0]];
        assert_eq!(finger_dynamics(twisted, &P).state, FingerState::Free);
    }

    #[test]
    fn zero_on_the_ground_truth_positive_when_violated() {
        let fingers = [
            [[0.0, 0.0, 0.0], [0.0, 40.0, 0.0], [0.0, 65.0, 0.0], [0.0, 85.0, 0.0]],
            [[0.0, 0.0, 0.0], [0.0, 40.0, 0.0], [0.0, 55.0, 20.0], [0.0, 50.0, 38.0]],
            [[0.0, 0.0, 0.0], [0.0, 40.0, 0.0], [0.0, 65.0, 0.0], [0.0, 75.0, 18.0]],
        ];
        for f in fingers {
            let g = finger_dynamics(f, &P);
            assert_eq!(finger_loss(f, &g, &P), 0.0, "{:?}", g.state);
            // Bending the tip sideways out of the plane / off the line is penalised.
            let mut bad = f;
            bad[3] = [30.0, bad[3][1] - 10.0, bad[3][2]];
            bad[2][0] = -15.0;
            assert!(finger_loss(bad, &g, &P) > 0.0, "{:?}", g.state);
        }
    }
}
