//! Redundancy removal (paper, "Data augmentation"): two frames are redundant when the largest
//! distance between corresponding joints is below a threshold (the paper: 10 mm). Frames are
//! visited in order and kept unless redundant with a frame already kept: a greedy, order-stable
//! subset. Exact; a grid hash on one joint finds the candidates, a second joint prunes them,
//! the full comparison decides.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

/// A multiply-xorshift hasher for grid cells (the default SipHash costs more than the search).
#[derive(Default)]
struct CellHasher(u64);

impl Hasher for CellHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(b as u64);
        }
    }
    fn write_i64(&mut self, x: i64) {
        self.write_u64(x as u64);
    }
    fn write_u64(&mut self, x: u64) {
        let h = (self.0 ^ x).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        self.0 = h ^ (h >> 29);
    }
}

type Grid = HashMap<[i64; 3], Vec<u32>, BuildHasherDefault<CellHasher>>;

/// The largest distance between corresponding joints of two frames is below `t` (mm).
#[inline]
fn within(a: &[[f64; 3]], b: &[[f64; 3]], t2: f64) -> bool {
    a.iter().zip(b).all(|(p, q)| {
        let (dx, dy, dz) = (p[0] - q[0], p[1] - q[1], p[2] - q[2]);
        dx * dx + dy * dy + dz * dz < t2
    })
}

/// The two joints whose positions vary most over the frames: the hash key and the pruner.
fn key_joints(poses: &[[f64; 3]], joints: usize) -> (usize, usize) {
    let n = (poses.len() / joints).max(1) as f64;
    let mut var: Vec<(f64, usize)> = (0..joints)
        .map(|j| {
            let (mut s, mut s2) = ([0.0; 3], 0.0);
            for p in poses.iter().skip(j).step_by(joints) {
                for k in 0..3 {
                    s[k] += p[k];
                }
                s2 += p[0] * p[0] + p[1] * p[1] + p[2] * p[2];
            }
            (s2 / n - (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]) / (n * n), j)
        })
        .collect();
    var.sort_by(|a, b| b.0.total_cmp(&a.0));
    (var[0].1, var.get(1).map_or(var[0].1, |v| v.1))
}

/// The frames kept by greedy redundancy removal, in order. `poses` holds `joints` joints per
/// frame (mm), frame-major; `threshold_mm` is the paper's 10 mm.
pub fn remove_redundant(poses: &[[f64; 3]], joints: usize, threshold_mm: f64) -> Vec<usize> {
    assert!(joints > 0 && poses.len().is_multiple_of(joints), "poses must be frames x joints");
    let frames = poses.len() / joints;
    let (a, b) = key_joints(poses, joints);
    let t2 = threshold_mm * threshold_mm;
    let cell = |p: [f64; 3]| p.map(|x| (x / threshold_mm).floor() as i64);
    let frame = |i: usize| &poses[i * joints..(i + 1) * joints];
    let mut grid = Grid::default();
    let mut kept = Vec::new();
    for i in 0..frames {
        let f = frame(i);
        let c = cell(f[a]);
        let mut redundant = false;
        'search: for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let Some(list) = grid.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) else { continue };
                    for &k in list {
                        let g = frame(k as usize);
                        let (p, q) = (f[b], g[b]);
                        let d2 = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2);
                        if d2 < t2 && within(f, g, t2) {
                            redundant = true;
                            break 'search;
                        }
                    }
                }
            }
        }
        if !redundant {
            grid.entry(c).or_default().push(i as u32);
            kept.push(i);
        }
    }
    kept
}

/// The same subset by comparing every frame with every kept frame: the reference.
pub fn remove_redundant_brute_force(poses: &[[f64; 3]], joints: usize, threshold_mm: f64) -> Vec<usize> {
    let t2 = threshold_mm * threshold_mm;
    let frame = |i: usize| &poses[i * joints..(i + 1) * joints];
    let mut kept: Vec<usize> = Vec::new();
    for i in 0..poses.len() / joints {
        if !kept.iter().any(|&k| within(frame(i), frame(k), t2)) {
            kept.push(i);
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::random::Rng;
    use proptest::prelude::*;

    #[test]
    fn keeps_the_first_of_near_duplicates() {
        let a = [[0.0, 0.0, 500.0], [10.0, 0.0, 500.0]];
        let near = [[3.0, 4.0, 500.0], [13.0, 0.0, 502.0]]; // max 5 mm away from a
        let far = [[0.0, 0.0, 500.0], [25.0, 0.0, 500.0]]; // one joint 15 mm away
        let poses: Vec<[f64; 3]> = [a, near, far, near].concat();
        assert_eq!(remove_redundant(&poses, 2, 10.0), vec![0, 2]);
        assert_eq!(remove_redundant(&poses, 2, 4.0), vec![0, 1, 2]);
    }

    /// Random walks: like video sequences, many frames are near their neighbours.
    fn walks(seed: u64, frames: usize, joints: usize) -> Vec<[f64; 3]> {
        let mut rng = Rng::new(seed);
        let mut pose: Vec<[f64; 3]> = (0..joints)
            .map(|_| [rng.uniform(-80.0, 80.0), rng.uniform(-80.0, 80.0), rng.uniform(500.0, 700.0)])
            .collect();
        let mut out = Vec::with_capacity(frames * joints);
        for f in 0..frames {
            if f % 200 == 0 {
                // A new sequence.
                pose.iter_mut().for_each(|p| {
                    *p = [rng.uniform(-80.0, 80.0), rng.uniform(-80.0, 80.0), rng.uniform(500.0, 700.0)]
                });
            }
            for p in pose.iter_mut() {
                for x in p.iter_mut() {
                    *x += rng.normal() * 2.5;
                }
            }
            out.extend_from_slice(&pose);
        }
        out
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 4, ..ProptestConfig::default() })]
        #[test]
        fn equals_brute_force_on_5000_poses(seed in any::<u64>(), threshold in 5.0f64..20.0) {
            let poses = walks(seed, 5000, 21);
            let fast = remove_redundant(&poses, 21, threshold);
            prop_assert_eq!(&fast, &remove_redundant_brute_force(&poses, 21, threshold));
            prop_assert!(fast.len() < 5000 && fast.len() > 50);
        }
    }
}
