//! Surface normals of a crop, from which the appearance loss takes the depth gradient of the
//! paper's section 3.3: `dI/du = s_x / s_z` (and `dI/dv = s_y / s_z`).
//!
//! Frame: x along u, y along v, z along depth away from the camera, all in mm. A normal here is
//! the unit geometric normal of the surface z = I(x, y), oriented towards the camera (n_z < 0):
//! n ∝ (I_x, I_y, -1). The paper's s is the same normal with z towards the camera, so
//! `s_x / s_z = -n_x / n_z = I_x` ([`depth_slope`]).

use crate::crop::Crop;

/// Depth slope (dI/dx, dI/dy), mm per mm, from a normal in the crop's metric frame.
#[inline]
pub fn depth_slope(n: [f32; 3]) -> [f32; 2] {
    [-n[0] / n[2], -n[1] / n[2]]
}

/// Fills `out` with one unit normal per crop pixel (row-major). Differences are central where
/// both neighbours are of the pixel's kind (hand or background), one-sided where one is, and
/// flat where none is, so the silhouette's depth jump never leaks into a normal. Hand pixels use
/// their metric pixel size at their depth; background pixels (the cone, defined per crop pixel)
/// use the size at the centre's depth.
pub fn surface_normals(crop: &Crop, out: &mut Vec<[f32; 3]>) {
    let s = crop.size();
    let (depth, hand) = (crop.depth(), crop.hand_mask());
    let t = crop.transform();
    let centre_px = t.mm_per_pixel(0.0) as f32;
    out.clear();
    out.reserve(s * s);
    // Difference along one axis: `prev`/`next` are neighbour indices if inside the crop.
    let diff = |p: usize, prev: Option<usize>, next: Option<usize>| -> f32 {
        let same = |q: Option<usize>| q.filter(|&q| hand[q] == hand[p]);
        match (same(prev), same(next)) {
            (Some(a), Some(b)) => (depth[b] - depth[a]) / 2.0,
            (Some(a), None) => depth[p] - depth[a],
            (None, Some(b)) => depth[b] - depth[p],
            (None, None) => 0.0,
        }
    };
    for j in 0..s {
        for i in 0..s {
            let p = j * s + i;
            let du = diff(p, (i > 0).then(|| p - 1), (i + 1 < s).then_some(p + 1));
            let dv = diff(p, (j > 0).then(|| p - s), (j + 1 < s).then_some(p + s));
            let px = if hand[p] { t.mm_per_pixel(depth[p] as f64) as f32 } else { centre_px };
            let (gx, gy) = (du / px, dv / px);
            let norm = (gx * gx + gy * gy + 1.0).sqrt();
            out.push([gx / norm, gy / norm, -1.0 / norm]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::CameraIntrinsics;
    use crate::crop::{CropSpec, CropTransform};
    use crate::depth_image::DepthImage;

    /// A tilted plane z = 500 + 0.5 x (x in mm) seen by an ideal camera: its normal is
    /// (0.5, 0, -1)/|.| everywhere on the plane, so the slope dI/dx must be 0.5.
    #[test]
    fn tilted_plane_has_its_analytic_normal() {
        let cam = CameraIntrinsics { fx: 300.0, fy: 300.0, cx: 160.0, cy: 120.0 };
        let mut img = DepthImage::zeros(320, 240);
        for v in 0..240 {
            for u in 0..320 {
                // Ray through (u, v): x = (u - cx) z / fx; solve z = 500 + 0.5 x.
                let a = (u as f64 - 160.0) / 300.0;
                let z = 500.0 / (1.0 - 0.5 * a);
                img.pixels_mut()[v * 320 + u] = z as f32;
            }
        }
        let t = CropTransform::new(cam, [0.0, 0.0, 500.0], CropSpec { cube_mm: 200.0, size: 96 }).unwrap();
        let crop = Crop::new(&img, t);
        let mut n = Vec::new();
        surface_normals(&crop, &mut n);
        // Nearest-neighbour sampling makes the sampled plane a staircase (single pixels are
        // off by up to the resampling ratio); over a patch the slope is the plane's.
        let patch: Vec<[f32; 2]> =
            (38..58).flat_map(|j| (38..58).map(move |i| j * 96 + i)).map(|p| depth_slope(n[p])).collect();
        let sx = patch.iter().map(|s| s[0]).sum::<f32>() / patch.len() as f32;
        assert!((sx - 0.5).abs() < 0.02, "{sx}");
        assert!(patch.iter().all(|s| s[1].abs() < 1e-3));
        assert!(n.iter().all(|v| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2] - 1.0).abs() < 1e-5));
    }

    #[test]
    fn silhouette_edges_do_not_leak() {
        let cam = CameraIntrinsics::MSRA;
        let mut img = DepthImage::zeros(320, 240);
        for v in 100..140 {
            for u in 140..180 {
                img.pixels_mut()[v * 320 + u] = 400.0;
            }
        }
        let t = CropTransform::new(cam, [0.0, 0.0, 400.0], CropSpec { cube_mm: 200.0, size: 64 }).unwrap();
        let crop = Crop::new(&img, t);
        let mut n = Vec::new();
        surface_normals(&crop, &mut n);
        for (p, h) in crop.hand_mask().iter().enumerate() {
            if *h {
                assert_eq!(n[p], [0.0, 0.0, -1.0], "flat hand pixel {p}");
            }
        }
    }
}
