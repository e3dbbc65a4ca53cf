//! How L_dyn's reconstruction (Algorithm 1, `handtree_core::finger_dynamics`) classifies
//! labels that are not exactly planar: the renderer's hands (whose fingers bend in one plane)
//! with Gaussian label noise added per joint coordinate, as a stand-in for annotated data (no
//! dataset with four-joint fingers is on this machine). For each noise level it prints the share
//! of fingers in each state and, for the coplanar ones, how often a bend through the other
//! 3-joint subsets (A,B,D and B,C,D, which the code does not constrain) would already violate
//! the hinge on the labels themselves (a loss that fires on the truth pulls predictions off it).
//!
//! Run: `cargo run --release -p handtree-data --example finger_states [-- FINGERS]`.

use handtree_core::finger_dynamics::{DynamicsParams, FingerState, finger_dynamics};
use handtree_core::{JointLayout, Rng};
use handtree_data::SynthConfig;
use handtree_data::synth::hand_model::joints;
use handtree_data::synth::pose_sampler::{sample_pose, sample_shape};
use nalgebra::Vector3;

/// The cosine of the angle between `a` and `b` (0 for a zero vector).
fn cosine(a: Vector3<f64>, b: Vector3<f64>) -> f64 {
    a.dot(&b) / (a.norm() * b.norm()).max(1e-12)
}

fn main() {
    let hands: usize = std::env::args().nth(1).map_or(20_000, |a| a.parse().expect("a number of hands"));
    let config = SynthConfig::default();
    let params = DynamicsParams::default();
    let chains = JointLayout::Canonical21.hand().dynamics.expect("four-joint fingers");
    println!(
        "{hands} synthetic hands x 4 fingers, default thresholds (rho = cos 20 deg, coplanar within 20 deg, degenerate below 5 deg)"
    );
    println!(
        "| label noise (mm, per coordinate) | collinear | coplanar | coplanar, one degenerate bend | free | coplanar fingers whose A,B,D or B,C,D bend violates rho on the labels |"
    );
    println!("|---|---|---|---|---|---|");
    for sigma in [0.0f64, 1.0, 2.0, 3.0, 5.0] {
        let mut rng = Rng::stream(7, sigma.to_bits());
        let mut counts = [0usize; 4];
        let (mut coplanar, mut violated) = (0usize, 0usize);
        for _ in 0..hands {
            let shape = sample_shape(&mut rng, &config.shape);
            let pose = sample_pose(&mut rng, &config.pose);
            let hand = joints(&shape, &pose);
            for chain in &chains {
                let f: [Vector3<f64>; 4] = chain.map(|j| {
                    hand[j] + Vector3::new(sigma * rng.normal(), sigma * rng.normal(), sigma * rng.normal())
                });
                let g = finger_dynamics(f.map(|p| [p.x, p.y, p.z]), &params);
                counts[g.state.code() as usize] += 1;
                if g.state == FingerState::Coplanar {
                    coplanar += 1;
                    let [a, b, c, d] = f;
                    let axis = Vector3::from(g.axis);
                    let abd = (b - a).cross(&(d - b));
                    let bcd = (c - b).cross(&(d - c));
                    if cosine(abd, axis) < params.rho || cosine(bcd, axis) < params.rho {
                        violated += 1;
                    }
                }
            }
        }
        let total = (4 * hands) as f64;
        let pct = |n: usize, of: f64| format!("{:.1} %", 100.0 * n as f64 / of);
        println!(
            "| {sigma} | {} | {} | {} | {} | {} |",
            pct(counts[0], total),
            pct(counts[1], total),
            pct(counts[2], total),
            pct(counts[3], total),
            pct(violated, coplanar.max(1) as f64)
        );
    }
}
