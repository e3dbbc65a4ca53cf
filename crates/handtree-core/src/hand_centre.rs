//! Hand centre estimation when no centres file is given: the hand is taken to be the nearest
//! sizeable blob (the field's usual assumption, e.g. DeepPrior's), its centre the centre of mass
//! of its points, refined a few times inside the cube.

use crate::camera::CameraIntrinsics;
use crate::depth_image::DepthImage;

/// Parameters of the centre estimate (all depths in mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CentreParams {
    /// Readings outside `[min_depth, max_depth]` are ignored.
    pub min_depth: f32,
    /// See `min_depth`.
    pub max_depth: f32,
    /// Pixels needed within 20 mm of depth for a depth to count as "the nearest surface"
    /// (so that isolated noisy pixels do not).
    pub min_pixels: usize,
    /// Depth band behind the nearest surface that may belong to the hand.
    pub band_mm: f32,
    /// Largest depth step between neighbouring pixels of one blob.
    pub max_step_mm: f32,
    /// Cube edge used by the refinement: about a hand's size, so that the forearm behind the
    /// wrist stops pulling the centre once it falls outside.
    pub cube_mm: f64,
    /// Most refinement iterations (centre of mass of the points inside the cube); refinement
    /// stops earlier once the centre moves by less than 0.5 mm.
    pub iterations: usize,
}

impl Default for CentreParams {
    fn default() -> Self {
        Self {
            min_depth: 100.0,
            max_depth: 2000.0,
            min_pixels: 30,
            band_mm: 150.0,
            max_step_mm: 30.0,
            cube_mm: 200.0,
            iterations: 10,
        }
    }
}

/// No hand-like surface was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("no hand found: fewer than {min_pixels} depth readings at any depth within range")]
pub struct NoHand {
    /// The pixel count that was required.
    pub min_pixels: usize,
}

/// Estimates the hand centre (camera mm) of `image`.
pub fn estimate_centre(
    image: &DepthImage,
    camera: &CameraIntrinsics,
    p: &CentreParams,
) -> Result<[f64; 3], NoHand> {
    let no_hand = NoHand { min_pixels: p.min_pixels };
    let near = nearest_surface(image, p).ok_or(no_hand)?;
    let blob = nearest_blob(image, p, near);
    if blob.len() < p.min_pixels {
        return Err(no_hand);
    }
    let points = blob.iter().map(|&i| {
        let (u, v) = (i % image.width(), i / image.width());
        camera.uvd_to_xyz([u as f64, v as f64, image.pixels()[i] as f64])
    });
    let mut centre = mean(points).ok_or(no_hand)?;
    for _ in 0..p.iterations {
        let Some(next) = mean_inside_cube(image, camera, centre, p) else { break };
        let moved = (0..3).map(|k| (next[k] - centre[k]).powi(2)).sum::<f64>().sqrt();
        centre = next;
        if moved < 0.5 {
            break;
        }
    }
    Ok(centre)
}

fn in_range(d: f32, p: &CentreParams) -> bool {
    d >= p.min_depth && d <= p.max_depth
}

/// The smallest depth d with at least `min_pixels` readings in [d, d + 20 mm].
fn nearest_surface(image: &DepthImage, p: &CentreParams) -> Option<f32> {
    let bins = (p.max_depth - p.min_depth).ceil() as usize + 1;
    let mut hist = vec![0usize; bins];
    for &d in image.pixels() {
        if in_range(d, p) {
            hist[(d - p.min_depth) as usize] += 1;
        }
    }
    const WINDOW: usize = 20;
    let mut count: usize = hist.iter().take(WINDOW).sum();
    for start in 0..bins {
        if count >= p.min_pixels {
            // The first non-empty bin of the window is the surface.
            let first = (start..bins).find(|&b| hist[b] > 0)?;
            return Some(p.min_depth + first as f32);
        }
        count -= hist[start];
        if start + WINDOW < bins {
            count += hist[start + WINDOW];
        }
    }
    None
}

/// The largest 4-connected blob of pixels within `band_mm` behind `near`, grown from the pixels
/// of the nearest 20 mm, with neighbour depth steps of at most `max_step_mm`.
fn nearest_blob(image: &DepthImage, p: &CentreParams, near: f32) -> Vec<usize> {
    let (w, h) = (image.width(), image.height());
    let px = image.pixels();
    let in_band = |d: f32| in_range(d, p) && d >= near && d <= near + p.band_mm;
    let mut seen = vec![false; w * h];
    let mut best: Vec<usize> = Vec::new();
    let mut stack = Vec::new();
    for seed in 0..w * h {
        if seen[seed] || !(in_band(px[seed]) && px[seed] <= near + 20.0) {
            continue;
        }
        let mut blob = Vec::new();
        seen[seed] = true;
        stack.push(seed);
        while let Some(i) = stack.pop() {
            blob.push(i);
            let (u, v) = (i % w, i / w);
            let neighbours = [
                (u > 0).then(|| i - 1),
                (u + 1 < w).then_some(i + 1),
                (v > 0).then(|| i - w),
                (v + 1 < h).then_some(i + w),
            ];
            for n in neighbours.into_iter().flatten() {
                if !seen[n] && in_band(px[n]) && (px[n] - px[i]).abs() <= p.max_step_mm {
                    seen[n] = true;
                    stack.push(n);
                }
            }
        }
        if blob.len() > best.len() {
            best = blob;
        }
    }
    best
}

/// Centre of mass of the readings whose 3D points lie inside the cube around `centre`.
fn mean_inside_cube(
    image: &DepthImage,
    cam: &CameraIntrinsics,
    centre: [f64; 3],
    p: &CentreParams,
) -> Option<[f64; 3]> {
    let half = p.cube_mm / 2.0;
    // The cube's image footprint at its nearest depth bounds the pixels to visit.
    let z_near = (centre[2] - half).max(1.0);
    let [cu, cv, _] = cam.xyz_to_uvd(centre);
    let (ru, rv) = (half * cam.fx.abs() / z_near, half * cam.fy.abs() / z_near);
    let clamp = |x: f64, n: usize| x.clamp(0.0, n as f64 - 1.0) as usize;
    let (u0, u1) = (clamp((cu - ru).floor(), image.width()), clamp((cu + ru).ceil(), image.width()));
    let (v0, v1) = (clamp((cv - rv).floor(), image.height()), clamp((cv + rv).ceil(), image.height()));
    let mut points = Vec::new();
    for v in v0..=v1 {
        for u in u0..=u1 {
            let d = image.at(u, v);
            if !in_range(d, p) {
                continue;
            }
            let q = cam.uvd_to_xyz([u as f64, v as f64, d as f64]);
            if (0..3).all(|k| (q[k] - centre[k]).abs() <= half) {
                points.push(q);
            }
        }
    }
    mean(points.into_iter())
}

fn mean(points: impl Iterator<Item = [f64; 3]>) -> Option<[f64; 3]> {
    let (mut s, mut n) = ([0.0; 3], 0usize);
    for q in points {
        for k in 0..3 {
            s[k] += q[k];
        }
        n += 1;
    }
    (n > 0).then(|| s.map(|x| x / n as f64))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A ball of radius 40 mm at 500 mm in front of a wall at 900 mm: the estimate lands at the
    /// ball's visible-surface centroid, a little in front of its centre.
    #[test]
    fn finds_the_nearest_blob_not_the_wall() {
        let cam = CameraIntrinsics::MSRA;
        let mut img = DepthImage::from_mm(320, 240, vec![900.0; 320 * 240]);
        let (bx, by, bz, r) = (30.0f64, -20.0f64, 500.0f64, 40.0f64);
        for v in 0..240 {
            for u in 0..320 {
                // Intersect the ray with the sphere.
                let d = [(u as f64 - cam.cx) / cam.fx, (v as f64 - cam.cy) / cam.fy, 1.0];
                let (a, b, c) = (
                    d[0] * d[0] + d[1] * d[1] + 1.0,
                    -2.0 * (d[0] * bx + d[1] * by + bz),
                    bx * bx + by * by + bz * bz - r * r,
                );
                let disc = b * b - 4.0 * a * c;
                if disc >= 0.0 {
                    img.pixels_mut()[v * 320 + u] = ((-b - disc.sqrt()) / (2.0 * a)) as f32;
                }
            }
        }
        // Some sensor noise: isolated near pixels must not capture the estimate.
        img.pixels_mut()[5] = 150.0;
        img.pixels_mut()[700] = 160.0;
        let c = estimate_centre(&img, &cam, &CentreParams::default()).unwrap();
        assert!((c[0] - bx).abs() < 3.0 && (c[1] - by).abs() < 3.0, "{c:?}");
        // The visible cap's centroid sits in front of the centre, by less than r/2 or so.
        assert!(c[2] > bz - r && c[2] < bz, "{c:?}");
    }

    #[test]
    fn empty_image_has_no_hand() {
        let img = DepthImage::zeros(64, 48);
        assert!(estimate_centre(&img, &CameraIntrinsics::MSRA, &CentreParams::default()).is_err());
    }
}
