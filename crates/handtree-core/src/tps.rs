//! A 3D thin-plate spline (Bookstein 1989, in 3D with the biharmonic kernel U(r) = r): the
//! smoothest map that sends every control point exactly onto its target, an affine part plus
//! radial terms. The paper's non-rigid augmentation warps the hand's point cloud with it.

use nalgebra::{DMatrix, DVector};

/// A fitted spline f(p) = A p + b + sum_i w_i |p - c_i|.
#[derive(Debug, Clone, PartialEq)]
pub struct ThinPlateSpline {
    centres: Vec<[f64; 3]>,
    /// Radial weights, one per centre.
    weights: Vec<[f64; 3]>,
    /// Rows: constant, then the x, y, z coefficients; columns: output x, y, z.
    affine: [[f64; 3]; 4],
}

/// The control points do not define a spline.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TpsError {
    /// Sources and targets differ in number, or there are fewer than four.
    #[error("a 3D thin-plate spline needs at least 4 control points with as many targets")]
    Count,
    /// Coincident or coplanar control points make the system singular.
    #[error("the control points are degenerate (coincident or all coplanar)")]
    Singular,
}

impl ThinPlateSpline {
    /// The spline mapping `sources[i]` to `targets[i]` (mm).
    pub fn fit(sources: &[[f64; 3]], targets: &[[f64; 3]]) -> Result<Self, TpsError> {
        let n = sources.len();
        if n < 4 || targets.len() != n {
            return Err(TpsError::Count);
        }
        let m = n + 4;
        let mut a = DMatrix::<f64>::zeros(m, m);
        for i in 0..n {
            for j in 0..n {
                a[(i, j)] = dist(sources[i], sources[j]);
            }
            let row = [1.0, sources[i][0], sources[i][1], sources[i][2]];
            for (k, &v) in row.iter().enumerate() {
                a[(i, n + k)] = v;
                a[(n + k, i)] = v;
            }
        }
        let lu = a.lu();
        let mut weights = vec![[0.0; 3]; n];
        let mut affine = [[0.0; 3]; 4];
        for axis in 0..3 {
            let mut rhs = DVector::<f64>::zeros(m);
            for i in 0..n {
                rhs[i] = targets[i][axis];
            }
            let x = lu.solve(&rhs).ok_or(TpsError::Singular)?;
            if x.iter().any(|v| !v.is_finite()) {
                return Err(TpsError::Singular);
            }
            for i in 0..n {
                weights[i][axis] = x[i];
            }
            for k in 0..4 {
                affine[k][axis] = x[n + k];
            }
        }
        Ok(Self { centres: sources.to_vec(), weights, affine })
    }

    /// The image of one point.
    #[inline]
    pub fn map(&self, p: [f64; 3]) -> [f64; 3] {
        let a = &self.affine;
        let mut out = std::array::from_fn(|k| a[0][k] + a[1][k] * p[0] + a[2][k] * p[1] + a[3][k] * p[2]);
        for (c, w) in self.centres.iter().zip(&self.weights) {
            let r = dist(p, *c);
            for k in 0..3 {
                out[k] += w[k] * r;
            }
        }
        out
    }

    /// Maps every point of `src` into `dst` (resized; no allocation once it has grown), in f32
    /// with the coordinates in separate arrays: the warp's hot path, laid out so that the loops
    /// over points vectorise.
    pub fn map_into(&self, src: &Points, dst: &mut Points) {
        let n = src.len();
        let a = self.affine.map(|r| r.map(|v| v as f32));
        dst.resize(n);
        for i in 0..n {
            let (x, y, z) = (src.x[i], src.y[i], src.z[i]);
            dst.x[i] = a[0][0] + a[1][0] * x + a[2][0] * y + a[3][0] * z;
            dst.y[i] = a[0][1] + a[1][1] * x + a[2][1] * y + a[3][1] * z;
            dst.z[i] = a[0][2] + a[1][2] * x + a[2][2] * y + a[3][2] * z;
        }
        for (c, w) in self.centres.iter().zip(&self.weights) {
            let (cx, cy, cz) = (c[0] as f32, c[1] as f32, c[2] as f32);
            let (wx, wy, wz) = (w[0] as f32, w[1] as f32, w[2] as f32);
            for i in 0..n {
                let (dx, dy, dz) = (src.x[i] - cx, src.y[i] - cy, src.z[i] - cz);
                let r = (dx * dx + dy * dy + dz * dz).sqrt();
                dst.x[i] += wx * r;
                dst.y[i] += wy * r;
                dst.z[i] += wz * r;
            }
        }
    }
}

/// Points with their coordinates in separate arrays (mm, f32).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Points {
    /// x coordinates.
    pub x: Vec<f32>,
    /// y coordinates.
    pub y: Vec<f32>,
    /// z coordinates.
    pub z: Vec<f32>,
}

impl Points {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.x.len()
    }
    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }
    /// Removes every point, keeping the allocations.
    pub fn clear(&mut self) {
        self.x.clear();
        self.y.clear();
        self.z.clear();
    }
    /// Appends a point.
    pub fn push(&mut self, p: [f32; 3]) {
        self.x.push(p[0]);
        self.y.push(p[1]);
        self.z.push(p[2]);
    }
    fn resize(&mut self, n: usize) {
        self.x.resize(n, 0.0);
        self.y.resize(n, 0.0);
        self.z.resize(n, 0.0);
    }
}

#[inline]
fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::random::Rng;

    fn points(seed: u64, n: usize) -> Vec<[f64; 3]> {
        let mut r = Rng::new(seed);
        (0..n).map(|_| [r.uniform(-80.0, 80.0), r.uniform(-80.0, 80.0), r.uniform(450.0, 650.0)]).collect()
    }

    #[test]
    fn maps_every_control_point_onto_its_target() {
        let src = points(1, 29);
        let mut r = Rng::new(2);
        let dst: Vec<[f64; 3]> = src.iter().map(|p| p.map(|x| x + r.uniform(-12.0, 12.0))).collect();
        let tps = ThinPlateSpline::fit(&src, &dst).unwrap();
        for (s, d) in src.iter().zip(&dst) {
            let m = tps.map(*s);
            for k in 0..3 {
                assert!((m[k] - d[k]).abs() < 1e-6, "{m:?} vs {d:?}");
            }
        }
    }

    #[test]
    fn is_the_identity_when_targets_equal_sources() {
        let src = points(3, 25);
        let tps = ThinPlateSpline::fit(&src, &src).unwrap();
        for p in points(4, 100) {
            let m = tps.map(p);
            for k in 0..3 {
                assert!((m[k] - p[k]).abs() < 1e-6);
            }
        }
        // An affine map is reproduced exactly everywhere (zero bending).
        let dst: Vec<[f64; 3]> =
            src.iter().map(|p| [1.1 * p[0] + 3.0, p[1] - 0.2 * p[2], p[2] + 5.0]).collect();
        let tps = ThinPlateSpline::fit(&src, &dst).unwrap();
        let p = [10.0, -20.0, 520.0];
        let m = tps.map(p);
        assert!(
            (m[0] - 14.0).abs() < 1e-6
                && (m[1] - (-20.0 - 104.0)).abs() < 1e-6
                && (m[2] - 525.0).abs() < 1e-6
        );
    }

    #[test]
    fn many_agrees_with_one_by_one() {
        let src = points(5, 21);
        let mut r = Rng::new(6);
        let dst: Vec<[f64; 3]> = src.iter().map(|p| p.map(|x| x + r.uniform(-8.0, 8.0))).collect();
        let tps = ThinPlateSpline::fit(&src, &dst).unwrap();
        let q = points(7, 50);
        let mut src = Points::default();
        q.iter().for_each(|p| src.push(p.map(|x| x as f32)));
        let mut dst = Points::default();
        tps.map_into(&src, &mut dst);
        for (i, p) in q.iter().enumerate() {
            let m = tps.map(*p);
            assert!(
                (m[0] as f32 - dst.x[i]).abs() < 0.05
                    && (m[1] as f32 - dst.y[i]).abs() < 0.05
                    && (m[2] as f32 - dst.z[i]).abs() < 0.05
            );
        }
    }

    #[test]
    fn degenerate_points_are_refused() {
        assert_eq!(ThinPlateSpline::fit(&[[0.0; 3]; 3], &[[0.0; 3]; 3]), Err(TpsError::Count));
        let flat: Vec<[f64; 3]> = (0..6).map(|i| [i as f64, (i * i) as f64, 0.0]).collect();
        assert!(ThinPlateSpline::fit(&flat, &flat).is_err());
    }
}
