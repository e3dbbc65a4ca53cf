//! The depth renderer of the synthetic scenes: exact ray casting of tapered capsules (round
//! cones), ellipsoids and planes (a wall, a table), each primitive visited only over its own
//! image bounding box (a plane: the whole image), into an exact z-buffer that covers the drawn
//! box only; then optional sensor effects.
//!
//! Camera frame here: x right, y down, z forward (mm), positive focal lengths. A pixel's ray is
//! `d = ((u - cx)/fx, (v - cy)/fy, 1)`, so a hit at ray parameter s has depth z = s.

use super::depth_noise::{NoiseBatch, noise_sigma_mm};
pub use handtree_core::PixelBox;
use handtree_core::rounding::round_half_away;
use handtree_core::{CameraIntrinsics, DepthImage, Rng};
use nalgebra::{Matrix3, Vector3};

/// A solid of the hand's flesh, in some frame (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Primitive {
    /// The union of the spheres swept from (a, ra) to (b, rb): a capsule with tapered body.
    RoundCone {
        /// First end.
        a: Vector3<f64>,
        /// Second end.
        b: Vector3<f64>,
        /// Radius at `a`.
        ra: f64,
        /// Radius at `b`.
        rb: f64,
    },
    /// An ellipsoid: centre, orthonormal axes (rows) and semi-axis lengths.
    Ellipsoid {
        /// Centre.
        centre: Vector3<f64>,
        /// Rows: the unit axes.
        axes: Matrix3<f64>,
        /// Semi-axis lengths along the axes.
        radii: Vector3<f64>,
    },
    /// A plane through `point` with unit `normal` (a wall or a table top): seen wherever a
    /// pixel's ray meets it at a depth of `near_z` or more (a table's front edge; 0 for a
    /// wall) and in the camera's range.
    Plane {
        /// A point of the plane.
        point: Vector3<f64>,
        /// Its unit normal (either side).
        normal: Vector3<f64>,
        /// Nearest depth of the plane that exists (mm).
        near_z: f64,
    },
}

impl Primitive {
    /// A round cone from (a, ra) to (b, rb).
    pub fn round_cone(a: Vector3<f64>, b: Vector3<f64>, ra: f64, rb: f64) -> Self {
        Primitive::RoundCone { a, b, ra, rb }
    }

    /// An ellipsoid.
    pub fn ellipsoid(centre: Vector3<f64>, axes: Matrix3<f64>, radii: Vector3<f64>) -> Self {
        Primitive::Ellipsoid { centre, axes, radii }
    }

    /// A plane through `point` with normal `normal` (normalised here), seen from depth
    /// `near_z` on.
    pub fn plane(point: Vector3<f64>, normal: Vector3<f64>, near_z: f64) -> Self {
        Primitive::Plane { point, normal: normal.normalize(), near_z }
    }

    /// The primitive moved by `p -> r p + t` (r orthogonal: a rotation, or a rotation and a
    /// mirror for a left hand; an ellipsoid's axes stay orthonormal either way).
    pub fn transformed(&self, r: &Matrix3<f64>, t: &Vector3<f64>) -> Self {
        match *self {
            Primitive::Plane { point, normal, near_z } => {
                // The edge depth is kept as it is: it means a depth in the frame moved to.
                Primitive::Plane { point: r * point + t, normal: r * normal, near_z }
            }
            Primitive::RoundCone { a, b, ra, rb } => {
                Primitive::RoundCone { a: r * a + t, b: r * b + t, ra, rb }
            }
            Primitive::Ellipsoid { centre, axes, radii } => {
                Primitive::Ellipsoid { centre: r * centre + t, axes: axes * r.transpose(), radii }
            }
        }
    }

    /// Depth of the first hit of the ray `s * d` (s > 0), if any. Exact; see `Prepared` for the
    /// fast version the renderer uses. Used by tests as the reference.
    pub fn hit(&self, d: Vector3<f64>) -> Option<f64> {
        let s = Prepared::new(self).depth(d.x as f32, d.y as f32);
        s.is_finite().then_some(f64::from(s))
    }

    /// Spheres that bound the primitive (not called for planes, which are unbounded).
    fn bounds(&self) -> [(Vector3<f64>, f64); 2] {
        match *self {
            Primitive::Plane { point, .. } => [(point, f64::INFINITY); 2],
            Primitive::RoundCone { a, b, ra, rb } => [(a, ra), (b, rb)],
            Primitive::Ellipsoid { centre, radii, .. } => {
                let r = radii.max();
                [(centre, r), (centre, r)]
            }
        }
    }
}

/// Farthest depth at which a plane is seen (mm): the range of the depth cameras simulated here;
/// a wall or table beyond it, or its far part towards the horizon, has no reading.
const PLANE_FAR_MM: f32 = 4500.0;

/// A primitive prepared for ray casting from the camera centre, in f32.
#[derive(Debug, Clone, Copy)]
enum Prepared {
    Cone {
        a: [f32; 3],
        a2r: f32, // |A|^2 - ra^2
        b: [f32; 3],
        b2r: f32, // |B|^2 - rb^2
        body: Option<ConeBody>,
    },
    Ellipsoid {
        /// Rows: axes divided by their radii.
        m: [[f32; 3]; 3],
        /// M C.
        k: [f32; 3],
        k2: f32, // |k|^2 - 1
    },
    Plane {
        n: [f32; 3],
        /// n . point: the hit is at s = np / (n . d).
        np: f32,
        near_z: f32,
    },
}

/// The tangent-cone part of a round cone (absent when one end sphere contains the other).
#[derive(Debug, Clone, Copy)]
struct ConeBody {
    w: [f32; 3],
    h0: f32, // -A.w
    c2: f32, // cos^2 of the half angle
    sn: f32, // sin of the half angle
    ra: f32,
    a0: f32,
    h_lo: f32,
    h_hi: f32,
    a: [f32; 3],
}

#[inline(always)]
fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Nearest positive root of s^2 dd - 2 s dc + c0 = 0 (a sphere-like quadric); infinity where
/// there is none. Written without branches, as every `*_depth` function below, so that a row of
/// pixels is cast several lanes at a time (see [`draw`]).
#[inline(always)]
fn near_root(dd: f32, dc: f32, c0: f32) -> f32 {
    let disc = dc * dc - dd * c0;
    let s = (dc - disc.sqrt()) / dd;
    if (disc >= 0.0) & (s > 0.0) { s } else { f32::INFINITY }
}

impl Prepared {
    fn new(p: &Primitive) -> Self {
        let f = |v: Vector3<f64>| [v.x as f32, v.y as f32, v.z as f32];
        match *p {
            Primitive::RoundCone { a, b, ra, rb } => {
                let ba = b - a;
                let len = ba.norm();
                let rr = ra - rb;
                let body = (len > rr.abs() + 1e-9).then(|| {
                    let w = ba / len;
                    let sn = rr / len;
                    let c2 = 1.0 - sn * sn;
                    let h0 = -a.dot(&w);
                    let a0 = c2 * (a.norm_squared() - h0 * h0) - (ra - h0 * sn).powi(2);
                    ConeBody {
                        w: f(w),
                        h0: h0 as f32,
                        c2: c2 as f32,
                        sn: sn as f32,
                        ra: ra as f32,
                        a0: a0 as f32,
                        h_lo: (ra * sn) as f32,
                        h_hi: (len + rb * sn) as f32,
                        a: f(a),
                    }
                });
                Prepared::Cone {
                    a: f(a),
                    a2r: (a.norm_squared() - ra * ra) as f32,
                    b: f(b),
                    b2r: (b.norm_squared() - rb * rb) as f32,
                    body,
                }
            }
            Primitive::Ellipsoid { centre, axes, radii } => {
                let mut m = [[0f32; 3]; 3];
                for i in 0..3 {
                    let row = axes.row(i) / radii[i];
                    m[i] = [row[0] as f32, row[1] as f32, row[2] as f32];
                }
                let k = [dot(m[0], f(centre)), dot(m[1], f(centre)), dot(m[2], f(centre))];
                Prepared::Ellipsoid { m, k, k2: dot(k, k) - 1.0 }
            }
            Primitive::Plane { point, normal, near_z } => {
                Prepared::Plane { n: f(normal), np: normal.dot(&point) as f32, near_z: near_z as f32 }
            }
        }
    }

    /// Depth of the first hit along d = (x, y, 1) (mm), infinity for a miss.
    #[inline(always)]
    fn depth(&self, x: f32, y: f32) -> f32 {
        match self {
            Prepared::Cone { a, a2r, b, b2r, body } => {
                let ends = ends_depth(x, y, *a, *a2r, *b, *b2r);
                body.as_ref().map_or(ends, |c| c.depth(x, y, ends))
            }
            Prepared::Ellipsoid { m, k, k2 } => ellipsoid_depth(x, y, m, *k, *k2),
            Prepared::Plane { n, np, near_z } => plane_depth(x, y, *n, *np, *near_z),
        }
    }
}

/// The nearer hit of a round cone's two end spheres along d = (x, y, 1).
#[inline(always)]
fn ends_depth(x: f32, y: f32, a: [f32; 3], a2r: f32, b: [f32; 3], b2r: f32) -> f32 {
    let (d, dd) = ([x, y, 1.0], x * x + y * y + 1.0);
    near_root(dd, dot(d, a), a2r).min(near_root(dd, dot(d, b), b2r))
}

impl ConeBody {
    /// The nearer of `best` and the hits of the lateral surface, (|Q|^2 - h^2) cos^2 = (ra - h
    /// sin)^2 with Q = s d - A and h = Q.w, valid between the two tangent circles.
    #[inline(always)]
    fn depth(&self, x: f32, y: f32, best: f32) -> f32 {
        let c = self;
        let (d, dd) = ([x, y, 1.0], x * x + y * y + 1.0);
        let hd = dot(d, c.w);
        let a2 = c.c2 * dd - hd * hd;
        let a1 = c.c2 * (-dot(d, c.a) - c.h0 * hd) + hd * c.sn * (c.ra - c.h0 * c.sn);
        let disc = a1 * a1 - a2 * c.a0;
        let solvable = (disc >= 0.0) & (a2.abs() > 1e-12);
        let sq = disc.sqrt();
        // The nearer root first, then the farther against what that left (`&`, not `&&`: no
        // branch, so that eight pixels are solved together).
        let (near, far) = ((-a1 - sq) / a2, (-a1 + sq) / a2);
        let on = |s: f32| {
            let h = s * hd + c.h0;
            solvable & (s > 0.0) & (h >= c.h_lo) & (h <= c.h_hi)
        };
        let best = if on(near) & (near < best) { near } else { best };
        if on(far) & (far < best) { far } else { best }
    }
}

/// An ellipsoid's first hit along d = (x, y, 1): a unit sphere in the frame of `m` (rows: axes
/// over radii), centred at `k`.
#[inline(always)]
fn ellipsoid_depth(x: f32, y: f32, m: &[[f32; 3]; 3], k: [f32; 3], k2: f32) -> f32 {
    let d = [x, y, 1.0];
    let md = [dot(m[0], d), dot(m[1], d), dot(m[2], d)];
    near_root(dot(md, md), dot(md, k), k2)
}

/// A plane's hit along d = (x, y, 1), seen from `near_z` to [`PLANE_FAR_MM`].
#[inline(always)]
fn plane_depth(x: f32, y: f32, n: [f32; 3], np: f32, near_z: f32) -> f32 {
    let nd = dot(n, [x, y, 1.0]);
    let s = np / nd;
    if (nd.abs() > 1e-9) & (s > 0.0) & (s >= near_z) & (s < PLANE_FAR_MM) { s } else { f32::INFINITY }
}

/// A primitive's signed distance in f32 (camera frame, mm): negative inside. Exact for round
/// cones (the distance to the swept spheres) and spheres, a first-order estimate for ellipsoids
/// (exact on the surface and along the axes, within a few % near it), which is what the smooth
/// union needs: it only reads distances within its blend radius of the surface.
#[derive(Debug, Clone, Copy)]
enum Distance {
    /// A round cone from a (radius r1) towards b (radius r2); `ba = b - a`, `l2 = |ba|^2`,
    /// `rr = r1 - r2`, `a2 = l2 - rr^2` (> 0: neither end sphere holds the other).
    Cone { a: [f32; 3], ba: [f32; 3], l2: f32, rr: f32, a2: f32, r1: f32, r2: f32 },
    /// A sphere (a round cone one of whose end spheres holds the other).
    Sphere { c: [f32; 3], r: f32 },
    /// An ellipsoid: rows of `m` are its axes, `inv_r` and `inv_r2` 1/radius and 1/radius^2.
    Ellipsoid { c: [f32; 3], m: [[f32; 3]; 3], inv_r: [f32; 3], inv_r2: [f32; 3] },
}

impl Distance {
    /// `None` for planes (never part of a smooth solid).
    fn new(p: &Primitive) -> Option<Self> {
        let f = |v: Vector3<f64>| [v.x as f32, v.y as f32, v.z as f32];
        Some(match *p {
            Primitive::Plane { .. } => return None,
            Primitive::RoundCone { a, b, ra, rb } => {
                let ba = b - a;
                let (l2, rr) = (ba.norm_squared(), ra - rb);
                let a2 = l2 - rr * rr;
                if a2 <= 1e-9 {
                    let (c, r) = if ra >= rb { (a, ra) } else { (b, rb) };
                    Distance::Sphere { c: f(c), r: r as f32 }
                } else {
                    let (l2, rr, a2) = (l2 as f32, rr as f32, a2 as f32);
                    Distance::Cone { a: f(a), ba: f(ba), l2, rr, a2, r1: ra as f32, r2: rb as f32 }
                }
            }
            Primitive::Ellipsoid { centre, axes, radii } => {
                let row = |i: usize| [axes[(i, 0)] as f32, axes[(i, 1)] as f32, axes[(i, 2)] as f32];
                let r = [radii.x as f32, radii.y as f32, radii.z as f32];
                Distance::Ellipsoid {
                    c: f(centre),
                    m: [row(0), row(1), row(2)],
                    inv_r: r.map(|x| 1.0 / x),
                    inv_r2: r.map(|x| 1.0 / (x * x)),
                }
            }
        })
    }

    /// The signed distance of `p` (mm).
    #[inline]
    fn at(&self, p: [f32; 3]) -> f32 {
        let sub = |a: [f32; 3], b: [f32; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
        match *self {
            Distance::Sphere { c, r } => dot(sub(p, c), sub(p, c)).sqrt() - r,
            Distance::Cone { a, ba, l2, rr, a2, r1, r2 } => {
                // Along the axis y (times l2) and across it x (times l2); the surface is the
                // end sphere at a below the tangent circle, the one at b beyond it, the cone's
                // side between (the comparison is that of the tangent point's height).
                let pa = sub(p, a);
                let y = dot(pa, ba);
                let z = y - l2;
                let q = [pa[0] * l2 - ba[0] * y, pa[1] * l2 - ba[1] * y, pa[2] * l2 - ba[2] * y];
                let x2 = dot(q, q);
                let (y2, z2) = (y * y * l2, z * z * l2);
                let k = rr.signum() * rr * rr * x2;
                let il2 = 1.0 / l2;
                if z.signum() * a2 * z2 > k {
                    (x2 + z2).sqrt() * il2 - r2
                } else if y.signum() * a2 * y2 < k {
                    (x2 + y2).sqrt() * il2 - r1
                } else {
                    ((x2 * a2 * il2).sqrt() + y * rr) * il2 - r1
                }
            }
            Distance::Ellipsoid { c, m, inv_r, inv_r2 } => {
                let d = sub(p, c);
                let q = [dot(m[0], d), dot(m[1], d), dot(m[2], d)];
                let k0 = [q[0] * inv_r[0], q[1] * inv_r[1], q[2] * inv_r[2]];
                let k1 = [q[0] * inv_r2[0], q[1] * inv_r2[1], q[2] * inv_r2[2]];
                let (k0, k1) = (dot(k0, k0).sqrt(), dot(k1, k1).sqrt());
                if k1 < 1e-12 {
                    -inv_r.iter().fold(f32::INFINITY, |a, &b| a.min(1.0 / b))
                } else {
                    k0 * (k0 - 1.0) / k1
                }
            }
        }
    }
}

/// The smooth union of two signed distances: their minimum, rounded within `k` (mm) of where they
/// meet by a quadratic fillet (lower by at most `k/4`). A polynomial smooth minimum: it leaves
/// each surface as it is where the other is `k` or more away.
#[inline]
fn smooth_min(a: f32, b: f32, k: f32) -> f32 {
    let h = (k - (a - b).abs()).max(0.0) / k;
    a.min(b) - h * h * k * 0.25
}

/// Draws `prims` into the z-buffer `px` (row length `w`; unset pixels +inf), keeping the
/// nearest hit per pixel.
fn draw(px: &mut [f32], w: usize, xs: &[f32], ys: &[f32], prims: &[(Prepared, PixelBox, f32, bool)]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has the feature the function is compiled for.
        unsafe { draw_avx2(px, w, xs, ys, prims) };
        return;
    }
    draw_in(px, w, xs, ys, prims);
}

/// [`draw`] in 8 lanes. The same IEEE operations in the same order as the scalar path (no fused
/// multiply-add: Rust never contracts), so every depth is the same bit for bit.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn draw_avx2(px: &mut [f32], w: usize, xs: &[f32], ys: &[f32], prims: &[(Prepared, PixelBox, f32, bool)]) {
    draw_in(px, w, xs, ys, prims);
}

/// One loop over the box's rows per kind of primitive, so that the pixels of a row are cast
/// without branches, several at a time ([`Prepared::depth`]'s match inside the pixel loop keeps
/// it scalar: 4x slower, criterion `render_256_exact`).
#[inline(always)]
fn draw_in(px: &mut [f32], w: usize, xs: &[f32], ys: &[f32], prims: &[(Prepared, PixelBox, f32, bool)]) {
    for (prim, pb, zmin, _) in prims {
        match prim {
            Prepared::Cone { a, a2r, b, b2r, body: Some(c) } => {
                draw_rows(px, w, xs, ys, pb, *zmin, |x, y| {
                    c.depth(x, y, ends_depth(x, y, *a, *a2r, *b, *b2r))
                })
            }
            Prepared::Cone { a, a2r, b, b2r, body: None } => {
                draw_rows(px, w, xs, ys, pb, *zmin, |x, y| ends_depth(x, y, *a, *a2r, *b, *b2r))
            }
            Prepared::Ellipsoid { m, k, k2 } => {
                draw_rows(px, w, xs, ys, pb, *zmin, |x, y| ellipsoid_depth(x, y, m, *k, *k2))
            }
            Prepared::Plane { n, np, near_z } => {
                draw_rows(px, w, xs, ys, pb, *zmin, |x, y| plane_depth(x, y, *n, *np, *near_z))
            }
        }
    }
}

/// Keeps the nearer of each pixel's depth and the primitive's in `pb`; pixels already nearer
/// than the primitive can be (`zmin`, mm) keep theirs.
#[inline(always)]
fn draw_rows(
    px: &mut [f32],
    w: usize,
    xs: &[f32],
    ys: &[f32],
    pb: &PixelBox,
    zmin: f32,
    depth: impl Fn(f32, f32) -> f32,
) {
    const LANES: usize = 8;
    #[inline(always)]
    fn keep_nearer(zs: &mut [f32], xs: &[f32], y: f32, zmin: f32, depth: &impl Fn(f32, f32) -> f32) {
        // Skipped where all are nearer than the primitive can be.
        if zs.iter().all(|&z| z <= zmin) {
            return;
        }
        for (z, &x) in zs.iter_mut().zip(xs) {
            let s = depth(x, y);
            *z = if (*z > zmin) & (s < *z) { s } else { *z };
        }
    }
    let n = pb.u1 - pb.u0;
    for v in pb.v0..pb.v1 {
        let y = ys[v];
        let row = &mut px[v * w + pb.u0..v * w + pb.u1];
        let xs = &xs[pb.u0..pb.u1];
        if n < LANES {
            keep_nearer(row, xs, y, zmin, &depth);
            continue;
        }
        // Eight pixels at a time; the last eight of the row overlap the ones before them where
        // the width is no multiple of eight (keeping the nearer depth twice changes nothing).
        for start in (0..n - LANES).step_by(LANES).chain([n - LANES]) {
            let (z8, x8) = (&mut row[start..start + LANES], &xs[start..start + LANES]);
            let z8: &mut [f32; LANES] = z8.try_into().expect("eight pixels");
            let x8: &[f32; LANES] = x8.try_into().expect("eight pixels");
            keep_nearer(z8, x8, y, zmin, &depth);
        }
    }
}

/// One primitive of the smooth solid: its distance, its image box widened by the fillet radius,
/// and a bounding sphere (centre, and its radius plus the fillet radius, squared) that rejects
/// points too far from it to matter before its distance is computed.
#[derive(Debug, Clone, Copy)]
struct SmoothPart {
    distance: Distance,
    wide: PixelBox,
    centre: [f32; 3],
    reach2: f32,
    /// The centres of its end spheres (a round cone's a and b; an ellipsoid's centre twice).
    ends: [Vector3<f64>; 2],
    /// Bit j: part j shares an end sphere with this one (the bones of one chain).
    adjacent: u64,
}

/// How far before the sharp hit a fillet's trace starts, in fillet radii: the fillet lies within
/// a quarter of the radius of the sharp solid, so a little beyond that.
const TRACE_BACK: f32 = 0.3;

/// The most parts of a smooth solid whose adjacency is tracked (a hand and its arm have 30);
/// beyond it parts are blended with every other.
const MAX_ADJACENT: usize = 64;

/// Marks the parts that share an end sphere (centres within 0.5 mm): a finger's consecutive
/// bones, a metacarpal and its finger's first bone. Their surfaces coincide around the shared
/// sphere, where a smooth minimum would swell the joint by k/4 all round; they are already
/// joined tangentially there, so they are not blended with each other.
fn mark_adjacent(parts: &mut [SmoothPart]) {
    let n = parts.len().min(MAX_ADJACENT);
    for i in 0..n {
        for j in 0..i {
            let shared = parts[i].ends.iter().any(|a| parts[j].ends.iter().any(|b| (a - b).norm() < 0.5));
            if shared {
                parts[i].adjacent |= 1 << j;
                parts[j].adjacent |= 1 << i;
            }
        }
    }
}

/// The smooth distance of a point from the parts' distances there, `(part, distance)`: the
/// smooth minimum of the nearest part's distance and that of the nearest part not adjacent to
/// it (see [`mark_adjacent`]); and the sharp distance, the nearest part's.
#[inline]
fn smooth_and_sharp(dists: &[(usize, f32)], parts: &[SmoothPart], k: f32) -> (f32, f32) {
    let (near, m) =
        dists.iter().fold((usize::MAX, f32::INFINITY), |b, &(i, d)| if d < b.1 { (i, d) } else { b });
    if near == usize::MAX {
        return (f32::INFINITY, f32::INFINITY);
    }
    let skip = parts[near].adjacent | if near < MAX_ADJACENT { 1 << near } else { 0 };
    let second = dists
        .iter()
        .filter(|&&(i, _)| i != near && (i >= MAX_ADJACENT || skip & (1 << i) == 0))
        .fold(f32::INFINITY, |b, &(_, d)| b.min(d));
    (smooth_min(m, second, k), m)
}

/// Moves the sharp union's hits in `area` onto the smooth solid of `parts` (fillet radius `k`,
/// mm; see [`Renderer::render_smooth`]): the solid whose distance is the smooth minimum of the
/// nearest part's distance and the nearest non-adjacent part's ([`smooth_and_sharp`]). (Folding
/// the smooth minimum over every part would lower the distance by k/4 per part where several
/// meet, as over the palm, and swell the hand by millimetres; two distances bound it by k/4.)
/// A pixel is left as it is unless the smooth distance at
/// its hit is below the sharp one, i.e. a second primitive lies within `k` of it. Then the ray is
/// traced, by steps of the smooth distance, from a little before the hit (further back while
/// that start is inside the solid, as on an oblique ray); the fillet's first hit is the new
/// depth. Only the parts near enough the hit to reach the traced stretch are evaluated.
#[allow(clippy::too_many_arguments)]
fn round_creases(
    px: &mut [f32],
    w: usize,
    area: PixelBox,
    xs: &[f32],
    ys: &[f32],
    parts: &[SmoothPart],
    near: &mut Vec<usize>,
    cand: &mut Vec<(usize, f32)>,
    along: &mut Vec<(usize, f32)>,
    k: f32,
) {
    const BACK: f32 = TRACE_BACK;
    // How often a trace may step further back.
    const BACK_STEPS: usize = 3;
    for v in area.v0..area.v1 {
        near.clear();
        near.extend((0..parts.len()).filter(|&i| (parts[i].wide.v0..parts[i].wide.v1).contains(&v)));
        let y = ys[v];
        for u in area.u0..area.u1 {
            let z = px[v * w + u];
            if !z.is_finite() {
                continue;
            }
            let x = xs[u];
            let p = [x * z, y * z, z];
            // The parts within reach of the hit, their distances there, the sharp distance m and
            // the smooth one f.
            cand.clear();
            for &i in near.iter() {
                let part = &parts[i];
                let c = [p[0] - part.centre[0], p[1] - part.centre[1], p[2] - part.centre[2]];
                if !(part.wide.u0..part.wide.u1).contains(&u) || dot(c, c) > part.reach2 {
                    continue;
                }
                cand.push((i, part.distance.at(p)));
            }
            let (f, m) = smooth_and_sharp(cand, parts, k);
            // No second surface within k of the hit: the fillet does not reach this pixel.
            if m - f < 1e-3 {
                continue;
            }
            let len = (x * x + y * y + 1.0).sqrt();
            let back = BACK * k / len;
            // A point t mm from the hit has distances within t of those at the hit, so a part
            // can round the traced stretch only if its distance at the hit is under
            // m + k + 2 t.
            let mut field = |s: f32, travel: f32| {
                let q = [x * s, y * s, s];
                let cutoff = m + k + 2.0 * travel;
                along.clear();
                along
                    .extend(cand.iter().filter(|c| c.1 < cutoff).map(|&(i, _)| (i, parts[i].distance.at(q))));
                smooth_and_sharp(along, parts, k).0
            };
            let mut travel = BACK * k;
            let mut s = z - back;
            let mut fs = field(s, travel);
            for _ in 0..BACK_STEPS {
                if fs >= 0.0 {
                    break;
                }
                s -= back;
                travel += BACK * k;
                fs = field(s, travel);
            }
            if fs < 0.0 {
                // A ray grazing the solid for longer than the traced stretch: its first entry is
                // not found, so the pixel keeps the sharp depth.
                continue;
            }
            // Depths are read to 0.05 mm (the sensors quantise to 1/8 mm at best).
            for _ in 0..16 {
                if fs < 0.05 {
                    break;
                }
                s += fs / len;
                fs = field(s, travel);
            }
            px[v * w + u] = s.min(z);
        }
    }
}

/// Sensor effects applied after rendering.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorEffects {
    /// Depth noise standard deviation at 1 m (mm); it grows with the square of the depth, as a
    /// structured-light sensor's does. 0 disables noise.
    pub noise_mm_at_1m: f64,
    /// Surfaces seen more obliquely than this (degrees) may have no reading.
    pub grazing_deg: f64,
    /// Probability that a grazing pixel has no reading.
    pub grazing_dropout: f64,
    /// Probability that any hand pixel has no reading.
    pub speckle: f64,
    /// Round depths to whole mm, as NYU's PNGs store them.
    pub quantise_mm: bool,
}

impl SensorEffects {
    /// No effects: the exact z-buffer.
    pub const NONE: SensorEffects = SensorEffects {
        noise_mm_at_1m: 0.0,
        grazing_deg: 90.0,
        grazing_dropout: 0.0,
        speckle: 0.0,
        quantise_mm: false,
    };
}

impl Default for SensorEffects {
    /// A Kinect-like sensor: ~1.5 mm noise at 1 m, grazing dropouts beyond 75 degrees, whole mm.
    fn default() -> Self {
        Self {
            noise_mm_at_1m: 1.5,
            grazing_deg: 75.0,
            grazing_dropout: 0.6,
            speckle: 0.0005,
            quantise_mm: true,
        }
    }
}

/// A reusable renderer for one camera: owns the depth frame it draws into and clears only the
/// box it drew last, so that a stream of frames costs the hand's box per frame, not the image.
pub struct Renderer {
    camera: CameraIntrinsics,
    image: DepthImage,
    drawn: PixelBox,
    xs: Vec<f32>,
    ys: Vec<f32>,
    /// Each primitive in view: prepared, its image box, its nearest depth, and whether it is
    /// part of the smooth solid.
    prepared: Vec<(Prepared, PixelBox, f32, bool)>,
    /// The smooth solid's primitives.
    smooth: Vec<SmoothPart>,
    /// Scratch: the smooth primitives whose widened box spans the current row.
    near: Vec<usize>,
    /// Scratch: the smooth primitives near the current pixel's hit, with their distances there.
    cand: Vec<(usize, f32)>,
    /// Scratch: those of them within reach of the point traced, with their distances there.
    along: Vec<(usize, f32)>,
    /// Scratch: the frame as it was before a sensor effect that reads neighbours.
    snapshot: Vec<f32>,
    /// Scratch: a row's noise draws ([`Renderer::apply_sensor`]).
    noise: NoiseBatch,
    /// Scratch: a row's steep pixels, 1 where the grazing test passes ([`Renderer::apply_sensor`]).
    steep: Vec<u8>,
}

impl Renderer {
    /// A renderer for a `width x height` camera; the sign of `fy` is ignored (y is down here).
    pub fn new(camera: CameraIntrinsics, width: usize, height: usize) -> Self {
        let cam = CameraIntrinsics { fx: camera.fx.abs(), fy: camera.fy.abs(), ..camera };
        let xs = (0..width).map(|u| ((u as f64 - cam.cx) / cam.fx) as f32).collect();
        let ys = (0..height).map(|v| ((v as f64 - cam.cy) / cam.fy) as f32).collect();
        Self {
            camera: cam,
            image: DepthImage::zeros(width, height),
            drawn: PixelBox::default(),
            xs,
            ys,
            prepared: Vec::new(),
            smooth: Vec::new(),
            near: Vec::new(),
            cand: Vec::new(),
            along: Vec::new(),
            snapshot: Vec::new(),
            noise: NoiseBatch::default(),
            steep: Vec::new(),
        }
    }

    /// The camera (y down).
    pub fn camera(&self) -> &CameraIntrinsics {
        &self.camera
    }

    /// The last rendered frame (mm, 0 = no reading).
    pub fn image(&self) -> &DepthImage {
        &self.image
    }

    /// The box the last frame was drawn into.
    pub fn drawn_box(&self) -> PixelBox {
        self.drawn
    }

    /// The image box that bounds a sphere (conservative), or `None` if it is not in front of
    /// the camera by at least 1 mm.
    fn sphere_box(&self, c: Vector3<f64>, r: f64) -> Option<[f64; 4]> {
        let (near, far) = (c.z - r, c.z + r);
        if near < 1.0 {
            return None;
        }
        let ratio = |n: f64| [n / near, n / far];
        let [x0, x1] = ratio(c.x - r);
        let [x2, x3] = ratio(c.x + r);
        let [y0, y1] = ratio(c.y - r);
        let [y2, y3] = ratio(c.y + r);
        let cam = &self.camera;
        Some([
            cam.fx * x0.min(x1) + cam.cx,
            cam.fy * y0.min(y1) + cam.cy,
            cam.fx * x2.max(x3) + cam.cx,
            cam.fy * y2.max(y3) + cam.cy,
        ])
    }

    /// Renders the primitives (camera frame, mm) into the frame, exactly: each pixel holds the
    /// depth of the nearest surface along its ray, 0 where no primitive is hit.
    pub fn render(&mut self, primitives: &[Primitive]) -> &DepthImage {
        self.render_smooth(primitives, 0, 0.0)
    }

    /// Renders the primitives as [`Renderer::render`] does, except that the first `smooth` of
    /// them are one smooth solid: where two of its surfaces meet within `radius_mm` they are
    /// joined by a fillet of that radius (a smooth minimum of their distances), as flesh closes
    /// the creases between a finger and the palm or between two fingers' roots, instead of the
    /// primitives' sharp intersection. Only the seen surface moves (towards the camera, by at
    /// most `radius_mm / 4`), where the ray's first hit of the sharp union lies within the radius
    /// of a second primitive: the fillet is found by sphere tracing the smooth distance from
    /// just before that hit. A radius of 0 renders the sharp union.
    pub fn render_smooth(&mut self, primitives: &[Primitive], smooth: usize, radius_mm: f64) -> &DepthImage {
        let whole = PixelBox::whole(self.image.width(), self.image.height());
        self.render_within(primitives, smooth, radius_mm, whole)
    }

    /// Renders as [`Renderer::render_smooth`] does, but only the pixels inside `window`: each of
    /// them gets exactly the depth the whole frame's render gives it (a pixel's depth depends on
    /// its own ray alone, fillets included), and the rest of the frame has no reading. For a
    /// consumer that reads part of the frame, as a training crop does: a scene's walls and body
    /// fill the whole image, the crop a tenth of it.
    pub fn render_within(
        &mut self,
        primitives: &[Primitive],
        smooth: usize,
        radius_mm: f64,
        window: PixelBox,
    ) -> &DepthImage {
        let (w, h) = (self.image.width(), self.image.height());
        let window = window.intersect(PixelBox::whole(w, h));
        // Clear what the previous frame drew.
        let old = self.drawn;
        for v in old.v0..old.v1 {
            self.image.pixels_mut()[v * w + old.u0..v * w + old.u1].fill(0.0);
        }
        self.prepared.clear();
        self.smooth.clear();
        let k = radius_mm.max(0.0) as f32;
        let mut all = PixelBox { u0: w, v0: h, u1: 0, v1: 0 };
        let mut solid = PixelBox { u0: w, v0: h, u1: 0, v1: 0 };
        for (i, p) in primitives.iter().enumerate() {
            let in_solid = i < smooth && k > 0.0;
            if let Primitive::Plane { .. } = p {
                // 1/z along the rays is linear in the image, so the plane's nearest point in
                // view is at a corner; no corner in front: not in view.
                let prepared = Prepared::new(p);
                let Primitive::Plane { point, normal, near_z } = *p else { unreachable!() };
                let (np, n) = (normal.dot(&point), normal);
                let (x0, x1, y0, y1) = (self.xs[0], self.xs[w - 1], self.ys[0], self.ys[h - 1]);
                let near = [(x0, y0), (x1, y0), (x0, y1), (x1, y1)]
                    .into_iter()
                    .filter_map(|(x, y)| {
                        let nd = n.x * x as f64 + n.y * y as f64 + n.z;
                        let s = np / nd;
                        (nd.abs() > 1e-9 && s > 0.0).then_some(s.max(near_z) as f32)
                    })
                    .fold(f32::INFINITY, f32::min);
                if near.is_finite() && !window.is_empty() {
                    all = all.union(window);
                    self.prepared.push((prepared, window, near, false));
                }
                continue;
            }
            let mut bb = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
            let mut zmin = f64::INFINITY;
            let mut visible = true;
            for (c, r) in p.bounds() {
                match self.sphere_box(c, r) {
                    Some(b) => {
                        bb = [bb[0].min(b[0]), bb[1].min(b[1]), bb[2].max(b[2]), bb[3].max(b[3])];
                        zmin = zmin.min(c.z - r);
                    }
                    None => visible = false,
                }
            }
            if !visible {
                continue;
            }
            let clamp = |x: f64, n: usize| x.clamp(0.0, n as f64) as usize;
            let pb = PixelBox {
                u0: clamp(bb[0].floor(), w),
                v0: clamp(bb[1].floor(), h),
                u1: clamp(bb[2].ceil() + 1.0, w),
                v1: clamp(bb[3].ceil() + 1.0, h),
            };
            if pb.is_empty() {
                continue;
            }
            // Drawn inside the window only; a part of the smooth solid outside it may still
            // round the surface inside it.
            let seen = pb.intersect(window);
            if !seen.is_empty() {
                all = all.union(seen);
                self.prepared.push((Prepared::new(p), seen, zmin as f32, in_solid));
            }
            if in_solid && let Some(distance) = Distance::new(p) {
                // A primitive this far from the pixel's ray can still round the surface hit.
                let margin =
                    (f64::from(k) * self.camera.fx.max(self.camera.fy) / zmin.max(1.0)).ceil() as usize + 1;
                let wide = pb.widened(margin, PixelBox::whole(w, h));
                let [(c0, r0), (c1, r1)] = p.bounds();
                let (c, r) = ((c0 + c1) / 2.0, (c1 - c0).norm() / 2.0 + r0.max(r1));
                // The farthest a part can be from a hit and still round the stretch traced
                // before it without stepping back (see `round_creases`).
                let reach = r + f64::from((1.0 + 2.0 * TRACE_BACK) * k);
                self.smooth.push(SmoothPart {
                    distance,
                    wide,
                    centre: [c.x as f32, c.y as f32, c.z as f32],
                    reach2: (reach * reach) as f32,
                    ends: [c0, c1],
                    adjacent: 0,
                });
                if !seen.is_empty() {
                    solid = solid.union(seen);
                }
            }
        }
        mark_adjacent(&mut self.smooth);
        if all.is_empty() {
            self.drawn = PixelBox::default();
            return &self.image;
        }
        // The smooth solid first (it is rounded before the rest is drawn over it), then nearest
        // primitives first, so that the depth test rejects most of the later ones.
        self.prepared.sort_by(|a, b| b.3.cmp(&a.3).then(a.2.total_cmp(&b.2)));
        let px = self.image.pixels_mut();
        for v in all.v0..all.v1 {
            px[v * w + all.u0..v * w + all.u1].fill(f32::INFINITY);
        }
        let solid_count = self.prepared.iter().take_while(|p| p.3).count();
        let (solid_prims, rest) = self.prepared.split_at(solid_count);
        draw(px, w, &self.xs, &self.ys, solid_prims);
        if !self.smooth.is_empty() {
            round_creases(
                px,
                w,
                solid,
                &self.xs,
                &self.ys,
                &self.smooth,
                &mut self.near,
                &mut self.cand,
                &mut self.along,
                k,
            );
        }
        draw(px, w, &self.xs, &self.ys, rest);
        for v in all.v0..all.v1 {
            for z in &mut px[v * w + all.u0..v * w + all.u1] {
                if !z.is_finite() {
                    *z = 0.0;
                }
            }
        }
        self.drawn = all;
        &self.image
    }

    /// Applies a sensor model to the last frame, inside the drawn box, drawing from `rng`.
    pub fn apply_model(&mut self, model: super::sensor::SensorModel, rng: &mut Rng) {
        let (area, focal) = (self.drawn, self.camera.fx);
        model.apply(&mut self.image, area, focal, rng, &mut self.snapshot);
    }

    /// Applies sensor effects to the last frame, inside the drawn box, drawing from `rng`.
    pub fn apply_sensor(&mut self, fx: &SensorEffects, rng: &mut Rng) {
        // The generator in a local while the passes draw from it, so that its state stays in
        // registers rather than being stored back after every draw.
        let mut local = rng.clone();
        self.sensor_passes(fx, &mut local);
        *rng = local;
    }

    /// [`Renderer::apply_sensor`]'s two passes over the drawn box.
    #[inline(always)]
    fn sensor_passes(&mut self, fx: &SensorEffects, rng: &mut Rng) {
        let (w, b) = (self.image.width(), self.drawn);
        let focal = self.camera.fx as f32;
        let tan_graze = (fx.grazing_deg.to_radians().tan()) as f32;
        let px = self.image.pixels_mut();
        // Grazing test on the exact surface, before noise: slope dz/dx from neighbours. A pixel
        // is dropped with probability `grazing_dropout` where the slope is steep and its four
        // neighbours have readings; a dropped pixel is marked negative, so the pixels right of
        // it and below it, tested after it, see a silhouette there and are left alone.
        if fx.grazing_dropout > 0.0 && fx.grazing_deg < 90.0 && b.u1 >= b.u0 + 3 {
            let steep = &mut self.steep;
            let (u0, n) = (b.u0 + 1, b.u1 - b.u0 - 2);
            for v in b.v0 + 1..b.v1.saturating_sub(1) {
                // The slope test on the row as rendered, several pixels at a time ...
                let (row, above, below) = (v * w + u0, (v - 1) * w + u0, (v + 1) * w + u0);
                steep.resize(n, 0);
                let (l, z, r) = (&px[row - 1..row + n - 1], &px[row..row + n], &px[row + 1..row + n + 1]);
                let (t, d) = (&px[above..above + n], &px[below..below + n]);
                for (k, flag) in steep.iter_mut().enumerate() {
                    let (z, l, r, t, d) = (z[k], l[k], r[k], t[k], d[k]);
                    let (gu, gv) = ((r - l) * 0.5, (d - t) * 0.5);
                    let slope = (gu * gu + gv * gv).sqrt() * focal / z;
                    let seen = (z > 0.0) & (l > 0.0) & (r > 0.0) & (t > 0.0) & (d > 0.0);
                    *flag = u8::from(seen & (slope > tan_graze));
                }
                // ... then the draws, in order, where it passed and no pixel before it that it
                // reads has been dropped.
                for (k, flags) in steep.chunks(8).enumerate() {
                    if flags.iter().all(|&f| f == 0) {
                        continue;
                    }
                    for (j, _) in flags.iter().enumerate().filter(|(_, f)| **f != 0) {
                        let i = v * w + u0 + 8 * k + j;
                        if px[i - 1] > 0.0 && px[i - w] > 0.0 && rng.chance(fx.grazing_dropout) {
                            px[i] = -px[i];
                        }
                    }
                }
            }
        }
        // Noise rounded to whole mm (the default sensor) is drawn for a row first and computed
        // after, several readings at a time: the same draws in the same order.
        let batched = fx.noise_mm_at_1m > 0.0 && fx.quantise_mm;
        let batch = &mut self.noise;
        for v in b.v0..b.v1 {
            batch.clear();
            let row = v * w + b.u0..v * w + b.u1;
            for (i, z) in row.clone().zip(&mut px[row]) {
                if *z < 0.0 || (*z > 0.0 && fx.speckle > 0.0 && rng.chance(fx.speckle)) {
                    *z = 0.0;
                } else if *z > 0.0 && batched {
                    batch.push(i, *z, rng);
                } else if *z > 0.0 {
                    if fx.noise_mm_at_1m > 0.0 {
                        let sigma = noise_sigma_mm(fx.noise_mm_at_1m, *z);
                        *z = (*z as f64 + sigma * rng.normal()).max(1.0) as f32;
                    } else if fx.quantise_mm {
                        *z = round_half_away(*z);
                    }
                }
            }
            batch.apply(px, fx.noise_mm_at_1m);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reference: first hit with the union of many spheres along the cone (marching in t).
    fn swept_spheres_hit(d: Vector3<f64>, a: Vector3<f64>, b: Vector3<f64>, ra: f64, rb: f64) -> Option<f64> {
        let dd = d.norm_squared();
        (0..=4000)
            .filter_map(|i| {
                let t = i as f64 / 4000.0;
                let c = a + (b - a) * t;
                let r = ra + (rb - ra) * t;
                let dc = d.dot(&c);
                let disc = dc * dc - dd * (c.norm_squared() - r * r);
                (disc >= 0.0).then(|| (dc - disc.sqrt()) / dd)
            })
            .min_by(f64::total_cmp)
    }

    #[test]
    fn round_cone_hits_match_swept_spheres() {
        let cases = [
            (Vector3::new(-20.0, 5.0, 500.0), Vector3::new(25.0, -10.0, 520.0), 12.0, 7.0),
            (Vector3::new(0.0, 0.0, 480.0), Vector3::new(0.0, 0.0, 530.0), 8.0, 14.0), // along the ray
            (Vector3::new(10.0, 40.0, 600.0), Vector3::new(-5.0, -30.0, 560.0), 10.0, 10.0),
        ];
        for (a, b, ra, rb) in cases {
            let prim = Primitive::round_cone(a, b, ra, rb);
            for i in -30..=30 {
                for j in -30..=30 {
                    let d = Vector3::new(i as f64 * 0.0025, j as f64 * 0.0025, 1.0);
                    let want = swept_spheres_hit(d, a, b, ra, rb);
                    let got = prim.hit(d);
                    match (want, got) {
                        (Some(w), Some(g)) => assert!((w - g).abs() < 0.05, "{d:?}: {w} vs {g}"),
                        (None, None) => {}
                        // Grazing rays may differ by the marching's resolution.
                        (w, g) => {
                            let ok = swept_spheres_hit(d * 1.0, a, b, ra + 0.05, rb + 0.05).is_some()
                                == g.is_some()
                                || swept_spheres_hit(d, a, b, (ra - 0.05).max(0.1), (rb - 0.05).max(0.1))
                                    .is_some()
                                    == g.is_some();
                            assert!(ok, "{d:?}: {w:?} vs {g:?}");
                        }
                    }
                }
            }
        }
    }

    /// The round cone's distance equals the distance to the union of its swept spheres (found
    /// by sampling them finely), outside it and inside; the ellipsoid's is zero on its surface
    /// and exact along its axes.
    #[test]
    fn distances_match_their_solids() {
        let mut rng = Rng::new(3);
        let cones = [
            (Vector3::new(-20.0, 5.0, 500.0), Vector3::new(25.0, -10.0, 520.0), 12.0, 7.0),
            (Vector3::new(0.0, 0.0, 480.0), Vector3::new(0.0, 0.0, 530.0), 8.0, 14.0),
            (Vector3::new(0.0, 0.0, 480.0), Vector3::new(0.0, 2.0, 480.0), 9.0, 3.0), // a sphere
        ];
        for (a, b, ra, rb) in cones {
            let d = Distance::new(&Primitive::round_cone(a, b, ra, rb)).unwrap();
            for _ in 0..400 {
                let p = (a + b) / 2.0
                    + Vector3::new(
                        rng.uniform(-40.0, 40.0),
                        rng.uniform(-40.0, 40.0),
                        rng.uniform(-40.0, 40.0),
                    );
                let want = (0..=4000)
                    .map(|i| {
                        let t = i as f64 / 4000.0;
                        (p - (a + (b - a) * t)).norm() - (ra + (rb - ra) * t)
                    })
                    .fold(f64::INFINITY, f64::min);
                let got = d.at([p.x as f32, p.y as f32, p.z as f32]) as f64;
                assert!((got - want).abs() < 0.02, "{p:?}: {got} vs {want}");
            }
        }
        let (c, radii) = (Vector3::new(10.0, -5.0, 600.0), Vector3::new(37.0, 42.0, 13.0));
        let d = Distance::new(&Primitive::ellipsoid(c, Matrix3::identity(), radii)).unwrap();
        for _ in 0..200 {
            let dir = Vector3::new(rng.normal(), rng.normal(), rng.normal()).normalize();
            // The surface point along dir: scale so that sum (x_i / r_i)^2 = 1.
            let q = dir / dir.component_div(&radii).norm();
            let on = c + q;
            assert!(d.at([on.x as f32, on.y as f32, on.z as f32]).abs() < 1e-3);
        }
        for (axis, r) in [(Vector3::x(), 37.0), (Vector3::z(), 13.0)] {
            let p = c + axis * (r + 5.0);
            assert!((d.at([p.x as f32, p.y as f32, p.z as f32]) - 5.0).abs() < 1e-3);
        }
    }

    /// A finger-like capsule meeting a palm-like ellipsoid: the blended render fills the crease
    /// (nearer the camera there by up to a quarter of the radius, no more), leaves every pixel
    /// farther than the radius from the crease exactly as the sharp union has it, keeps the
    /// silhouette, and does not round a primitive left out of the smooth solid. Radius 0 is the
    /// sharp render, bit for bit.
    #[test]
    fn blended_surface_fills_creases_only() {
        let cam = CameraIntrinsics { fx: 500.0, fy: 500.0, cx: 160.0, cy: 120.0 };
        let palm = Primitive::ellipsoid(
            Vector3::new(0.0, 0.0, 500.0),
            Matrix3::identity(),
            Vector3::new(40.0, 40.0, 12.0),
        );
        // The finger lies on the palm's front, along y, from its middle out past its edge.
        let finger =
            Primitive::round_cone(Vector3::new(0.0, 0.0, 482.0), Vector3::new(0.0, 80.0, 482.0), 8.0, 8.0);
        let k = 8.0;
        let mut r = Renderer::new(cam, 320, 240);
        let sharp = r.render(&[palm, finger]).clone();
        assert_eq!(r.render_smooth(&[palm, finger], 2, 0.0).pixels(), sharp.pixels());
        let smooth = r.render_smooth(&[palm, finger], 2, k).clone();
        let dist = [palm, finger].map(|p| Distance::new(&p).unwrap());
        let (mut filled, mut deepest) = (0, 0.0f32);
        for v in 0..240 {
            for u in 0..320 {
                let (a, b) = (sharp.at(u, v), smooth.at(u, v));
                assert_eq!(a > 0.0, b > 0.0, "silhouette changed at ({u}, {v})");
                assert!(b <= a + 1e-3, "({u}, {v}) pushed back: {b} behind {a}");
                // The fillet's point lies within k/4 of the sharp solid (the smooth minimum
                // is never more than k/4 below the minimum).
                let ray = [(u as f32 - 160.0) / 500.0, (v as f32 - 120.0) / 500.0, 1.0];
                let p = ray.map(|c| c * b);
                let sharp_distance = dist.iter().map(|d| d.at(p)).fold(f32::INFINITY, f32::min);
                assert!(b == 0.0 || sharp_distance <= k as f32 / 4.0 + 0.05, "({u}, {v}): {sharp_distance}");
                if a - b > 0.3 {
                    filled += 1;
                    deepest = deepest.max(a - b);
                    // Only near the crease: the finger's side, within its radius + k of its axis.
                    let x_mm = (u as f32 - 160.0) * b / 500.0;
                    assert!(x_mm.abs() < 8.0 + k as f32, "({u}, {v}) is far from the crease");
                }
            }
        }
        assert!(filled > 40, "the crease was not filled: {filled} pixels");
        assert!(deepest > 1.0, "fillet depth {deepest}");
        // Far from the crease (the palm's open part, the finger's top), nothing moved.
        assert_eq!(smooth.at(160 - 30, 120 - 20), sharp.at(160 - 30, 120 - 20));
        assert_eq!(smooth.at(160, 120 + 40), sharp.at(160, 120 + 40));
        // The finger outside the solid: the sharp render.
        assert_eq!(r.render_smooth(&[palm, finger], 1, k).pixels(), sharp.pixels());
    }

    /// The row loop casts eight pixels at a time (in AVX2 where the CPU has it, in the baseline's
    /// lanes otherwise): its depths equal each ray cast alone and kept where nearer than the
    /// pixel's and than the primitive's nearest depth, bit for bit, for every kind of primitive,
    /// boxes narrower than eight pixels and widths no multiple of eight included.
    #[test]
    fn rows_cast_eight_at_a_time_equal_rays_cast_one_by_one() {
        let (w, h) = (64usize, 40usize);
        let xs: Vec<f32> = (0..w).map(|u| (u as f32 - 31.5) / 120.0).collect();
        let ys: Vec<f32> = (0..h).map(|v| (v as f32 - 19.5) / 120.0).collect();
        let mut rng = Rng::new(11);
        let v3 = |rng: &mut Rng, r: f64, z: f64| {
            Vector3::new(rng.uniform(-r, r), rng.uniform(-r, r), z + rng.uniform(-r, r))
        };
        let mut changed = 0;
        for trial in 0..40 {
            let mut prims = Vec::new();
            for _ in 0..6 {
                let p = match rng.below(4) {
                    0 => {
                        Primitive::round_cone(v3(&mut rng, 60.0, 500.0), v3(&mut rng, 60.0, 500.0), 12.0, 6.0)
                    }
                    // One end sphere holding the other: no lateral surface.
                    1 => {
                        Primitive::round_cone(v3(&mut rng, 60.0, 500.0), v3(&mut rng, 3.0, 500.0), 20.0, 4.0)
                    }
                    2 => {
                        let axes =
                            nalgebra::Rotation3::from_euler_angles(rng.normal(), rng.normal(), rng.normal());
                        Primitive::ellipsoid(
                            v3(&mut rng, 60.0, 520.0),
                            *axes.matrix(),
                            Vector3::new(30.0, 18.0, 9.0),
                        )
                    }
                    _ => Primitive::plane(v3(&mut rng, 20.0, 700.0), v3(&mut rng, 0.5, -1.0), 300.0),
                };
                let (u0, v0) = (rng.below(w), rng.below(h));
                let (u1, v1) = (u0 + 1 + rng.below(w - u0), v0 + 1 + rng.below(h - v0));
                let zmin = if trial % 2 == 0 { 0.0 } else { rng.uniform(400.0, 560.0) as f32 };
                prims.push((Prepared::new(&p), PixelBox { u0, v0, u1, v1 }, zmin, false));
            }
            let start: Vec<f32> = (0..w * h)
                .map(|_| if rng.chance(0.3) { f32::INFINITY } else { rng.uniform(420.0, 620.0) as f32 })
                .collect();
            let mut want = start.clone();
            for (prim, pb, zmin, _) in &prims {
                for v in pb.v0..pb.v1 {
                    for u in pb.u0..pb.u1 {
                        let z = &mut want[v * w + u];
                        let s = prim.depth(xs[u], ys[v]);
                        if *z > *zmin && s < *z {
                            *z = s;
                        }
                    }
                }
            }
            let (mut lanes, mut dispatched) = (start.clone(), start.clone());
            draw_in(&mut lanes, w, &xs, &ys, &prims);
            draw(&mut dispatched, w, &xs, &ys, &prims);
            let bits = |v: &[f32]| v.iter().map(|z| z.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&lanes), bits(&want), "trial {trial}, baseline lanes");
            assert_eq!(bits(&dispatched), bits(&want), "trial {trial}, dispatched");
            changed += want.iter().zip(&start).filter(|(a, b)| a != b).count();
        }
        assert!(changed > 2000, "{changed} pixels drawn over");
    }

    #[test]
    fn ellipsoid_hit_is_exact_on_its_axes() {
        let prim = Primitive::ellipsoid(
            Vector3::new(0.0, 0.0, 500.0),
            Matrix3::identity(),
            Vector3::new(40.0, 20.0, 10.0),
        );
        assert!((prim.hit(Vector3::new(0.0, 0.0, 1.0)).unwrap() - 490.0).abs() < 1e-3);
        // Turn it a quarter about the camera's y axis around its centre: the 40 mm axis now lies
        // along the ray.
        let r = Matrix3::new(0.0, 0.0, 1.0, 0.0, 1.0, 0.0, -1.0, 0.0, 0.0);
        let c = Vector3::new(0.0, 0.0, 500.0);
        let rotated = prim.transformed(&r, &(c - r * c));
        assert!((rotated.hit(Vector3::new(0.0, 0.0, 1.0)).unwrap() - 460.0).abs() < 1e-3);
        // 30 mm to the side is now outside (the 10 mm axis lies along x).
        assert!(rotated.hit(Vector3::new(30.0 / 500.0, 0.0, 1.0)).is_none());
    }

    /// A wall 1 m away facing the camera fills the image at its exact depth along each ray; a
    /// ball in front of it wins the depth test; a wall beyond the range is not seen.
    #[test]
    fn a_plane_fills_the_image_behind_nearer_surfaces() {
        let cam = CameraIntrinsics { fx: 500.0, fy: 500.0, cx: 160.0, cy: 120.0 };
        let mut r = Renderer::new(cam, 320, 240);
        let wall = Primitive::plane(Vector3::new(0.0, 0.0, 1000.0), Vector3::new(0.0, 0.0, -1.0), 0.0);
        let ball =
            Primitive::round_cone(Vector3::new(0.0, 0.0, 600.0), Vector3::new(0.0, 0.0, 600.0), 40.0, 40.0);
        let img = r.render(&[wall, ball]);
        assert!((img.at(0, 0) - 1000.0).abs() < 1e-3, "corner {}", img.at(0, 0));
        assert!((img.at(160, 120) - 560.0).abs() < 1e-3);
        assert!(img.pixels().iter().all(|&z| z > 0.0), "the wall covers every pixel");
        let far = Primitive::plane(Vector3::new(0.0, 0.0, 6000.0), Vector3::new(0.0, 0.0, -1.0), 0.0);
        let img = r.render(&[far]);
        assert!(img.pixels().iter().all(|&z| z == 0.0), "beyond the range: no reading");
    }

    #[test]
    fn renders_a_sphere_exactly_and_clears_the_previous_box() {
        let cam = CameraIntrinsics { fx: 500.0, fy: 500.0, cx: 160.0, cy: 120.0 };
        let mut r = Renderer::new(cam, 320, 240);
        let sphere =
            Primitive::round_cone(Vector3::new(0.0, 0.0, 400.0), Vector3::new(0.0, 0.0, 400.0), 30.0, 30.0);
        let img = r.render(&[sphere]);
        assert!((img.at(160, 120) - 370.0).abs() < 1e-3);
        assert_eq!(img.at(0, 0), 0.0);
        // The silhouette radius: 30 mm at ~400 mm is about 37.6 px (tangent cone).
        let radius_px = 500.0 * 30.0 / (400.0f64 * 400.0 - 900.0).sqrt();
        let inside = img.pixels().iter().filter(|&&z| z > 0.0).count() as f64;
        let area = std::f64::consts::PI * radius_px * radius_px;
        assert!((inside - area).abs() / area < 0.03, "{inside} vs {area}");
        let moved =
            Primitive::round_cone(Vector3::new(80.0, 0.0, 400.0), Vector3::new(80.0, 0.0, 400.0), 10.0, 10.0);
        let img = r.render(&[moved]);
        assert_eq!(img.at(160, 120), 0.0, "previous frame not cleared");
        assert!(img.at(260, 120) > 0.0);
    }

    /// The sensor effects with the row's slope test and noise computed several pixels at a time
    /// give, bit for bit, the grazing test, each pixel's noise drawn and rounded in turn
    /// (speckles interleaved with the draws), and leave the generator where the pixel-by-pixel
    /// loops leave it.
    #[test]
    fn batched_sensor_noise_equals_the_pixel_by_pixel_effects() {
        let cam = CameraIntrinsics { fx: 500.0, fy: 500.0, cx: 160.0, cy: 120.0 };
        let mut r = Renderer::new(cam, 320, 240);
        let wall = Primitive::plane(Vector3::new(0.0, 0.0, 1500.0), Vector3::new(0.2, 0.1, -1.0), 0.0);
        let ball = Primitive::round_cone(
            Vector3::new(20.0, 0.0, 600.0),
            Vector3::new(-30.0, 40.0, 650.0),
            40.0,
            25.0,
        );
        let fx = SensorEffects { speckle: 0.02, ..SensorEffects::default() };
        r.render(&[wall, ball]);
        let mut want = r.image.clone();
        let (mut rng, mut reference) = (Rng::new(21), Rng::new(21));
        r.apply_sensor(&fx, &mut rng);
        // The grazing pass as the renderer runs it, then the per-pixel loop it replaced.
        let w = want.width();
        let tan_graze = fx.grazing_deg.to_radians().tan() as f32;
        let px = want.pixels_mut();
        let (mut dropped, mut beside_a_drop) = (0, 0);
        for v in 1..239 {
            for u in 1..319 {
                let i = v * w + u;
                let z = px[i];
                let (l, rr, t, d) = (px[i - 1], px[i + 1], px[i - w], px[i + w]);
                // Steep beside a pixel dropped just before: the renderer must skip it too.
                beside_a_drop += usize::from(z > 0.0 && (l < 0.0 || t < 0.0));
                if z <= 0.0 || l <= 0.0 || rr <= 0.0 || t <= 0.0 || d <= 0.0 {
                    continue;
                }
                let slope = (((rr - l) * 0.5).powi(2) + ((d - t) * 0.5).powi(2)).sqrt() * 500.0 / z;
                if slope > tan_graze && reference.chance(fx.grazing_dropout) {
                    px[i] = -z;
                    dropped += 1;
                }
            }
        }
        assert!(dropped > 100 && beside_a_drop > 50, "{dropped} dropped, {beside_a_drop} beside a drop");
        for z in px.iter_mut() {
            if *z < 0.0 || (*z > 0.0 && reference.chance(fx.speckle)) {
                *z = 0.0;
            } else if *z > 0.0 {
                let sigma = fx.noise_mm_at_1m * (*z as f64 / 1000.0).powi(2);
                *z = ((*z as f64 + sigma * reference.normal()).max(1.0) as f32).round();
            }
        }
        let got = r.image.pixels();
        assert!(got.iter().filter(|&&z| z > 0.0).count() > 50_000, "a frame full of readings");
        assert!(got.iter().zip(want.pixels()).all(|(a, b)| a.to_bits() == b.to_bits()));
        assert_eq!(rng, reference);
    }
}
