//! The cube crop of the paper (section 3.1, "Network details"; derivatives in section 3.3): a
//! cube of `cube_mm` around the hand centre, projected to the image, cropped and resized to
//! S x S by nearest neighbour, with depth relative to the centre (zero-mean) and the paper's cone
//! background `5 sqrt((u - S/2)^2 + (v - S/2)^2) + 100` where the cube holds no hand.
//!
//! Crop frame: u_c, v_c in crop pixels (pixel centres at integers), z_c = z - M^z in mm, where M
//! is the centre. For a camera point (x, y, z) with image projection (u, v):
//! `u_c = (u - M^u) s_u + S/2`, `s_u = S M^z / (c |f_x|)` (and likewise v), exactly the paper's
//! `j^u` with `scale_x = w M^z / (c f_x)`.
//!
//! A crop can be *rolled* (`CropTransform::rolled`): seen by the camera turned by an angle
//! about the ray through the centre, so that the hand turns in the crop's plane. That turn is a
//! rotation R of camera space about an axis through the camera's origin, so each crop pixel
//! sees one ray of the camera as it is (a homography of the image, no occlusion changes) and the
//! crop is exact: a point P of the camera appears in the rolled crop where R P appears in the
//! unrolled one. `forward` and `inverse` include R; `to_crop_camera` gives the labels in the
//! turned camera, the frame the network reads and predicts in.

use crate::camera::CameraIntrinsics;
use crate::depth_image::{DepthImage, PixelBox};

/// Size of the crop: the cube's edge in mm and the output side in pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CropSpec {
    /// Edge of the cube around the hand centre (mm).
    pub cube_mm: f64,
    /// Side of the square output crop (pixels); the paper uses 192.
    pub size: usize,
}

impl Default for CropSpec {
    /// The paper's 192 x 192 crop of a 300 mm cube (the cube NYU is usually cropped with).
    fn default() -> Self {
        Self { cube_mm: 300.0, size: 192 }
    }
}

/// A hand centre that cannot define a crop.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("hand centre ({x:.1}, {y:.1}, {z:.1}) mm cannot define a crop: depth must be positive and finite")]
pub struct BadCentre {
    /// x (mm).
    pub x: f64,
    /// y (mm).
    pub y: f64,
    /// z (mm).
    pub z: f64,
}

/// The exact mapping between camera mm and the crop frame, for one centre and cube.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CropTransform {
    camera: CameraIntrinsics,
    centre: [f64; 3],
    centre_uv: [f64; 2],
    scale: [f64; 2],
    spec: CropSpec,
    /// The roll (radians) about the ray through the centre, right-handed about the direction
    /// from the camera to the centre.
    roll: f64,
    /// R, the rotation of the roll (row-major): camera point P to the turned camera's R P.
    rotation: [[f64; 3]; 3],
}

const IDENTITY: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

#[inline]
fn rotate(r: &[[f64; 3]; 3], p: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2])
}

#[inline]
fn rotate_back(r: &[[f64; 3]; 3], p: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| r[0][i] * p[0] + r[1][i] * p[1] + r[2][i] * p[2])
}

impl CropTransform {
    /// The transform of the cube `spec` centred on `centre` (camera mm).
    pub fn new(camera: CameraIntrinsics, centre: [f64; 3], spec: CropSpec) -> Result<Self, BadCentre> {
        let [x, y, z] = centre;
        if !(z > 0.0 && z.is_finite() && x.is_finite() && y.is_finite()) {
            return Err(BadCentre { x, y, z });
        }
        let [mu, mv, _] = camera.xyz_to_uvd(centre);
        let s = spec.size as f64 * z / spec.cube_mm;
        Ok(Self {
            camera,
            centre,
            centre_uv: [mu, mv],
            scale: [s / camera.fx.abs(), s / camera.fy.abs()],
            spec,
            roll: 0.0,
            rotation: IDENTITY,
        })
    }

    /// The same cube seen by the camera turned by `roll` radians about the ray through the
    /// centre (right-handed about the direction from the camera to the centre; replaces any
    /// earlier roll). The centre stays where it is, in camera and in crop.
    pub fn rolled(self, roll: f64) -> Self {
        let [x, y, z] = self.centre;
        let n = (x * x + y * y + z * z).sqrt();
        let [a, b, c] = [x / n, y / n, z / n];
        let (s, k) = (roll.sin(), 1.0 - roll.cos());
        let rotation = [
            [1.0 - k * (b * b + c * c), k * a * b - s * c, k * a * c + s * b],
            [k * a * b + s * c, 1.0 - k * (a * a + c * c), k * b * c - s * a],
            [k * a * c - s * b, k * b * c + s * a, 1.0 - k * (a * a + b * b)],
        ];
        Self { roll, rotation, ..self }
    }

    /// The roll (radians) about the ray through the centre; 0 for the camera as it is.
    pub fn roll(&self) -> f64 {
        self.roll
    }

    /// The roll that turns the crop's pixels by `pixel_angle` radians about its centre (angles
    /// measured from +u towards +v, v pointing down the crop). The two differ in sign where
    /// the camera's v axis points up its y (a y-up camera); off the optical axis the turn of
    /// the crop is this angle at the centre.
    pub fn roll_for_pixel_turn(&self, pixel_angle: f64) -> f64 {
        pixel_angle * (self.camera.fx * self.camera.fy).signum()
    }

    /// A camera point (mm) in the turned camera: R P. The frame of the network's labels and
    /// predictions for this crop; the identity without a roll.
    #[inline]
    pub fn to_crop_camera(&self, p: [f64; 3]) -> [f64; 3] {
        rotate(&self.rotation, p)
    }

    /// A point of the turned camera (mm) back in the camera: the inverse of `to_crop_camera`.
    #[inline]
    pub fn from_crop_camera(&self, p: [f64; 3]) -> [f64; 3] {
        rotate_back(&self.rotation, p)
    }

    /// The camera.
    pub fn camera(&self) -> &CameraIntrinsics {
        &self.camera
    }

    /// The hand centre M (camera mm).
    pub fn centre(&self) -> [f64; 3] {
        self.centre
    }

    /// The cube and output size.
    pub fn spec(&self) -> CropSpec {
        self.spec
    }

    /// Crop pixels per image pixel along u and v.
    pub fn scale(&self) -> [f64; 2] {
        self.scale
    }

    /// Camera point (mm) to the crop frame (u_c, v_c px; z_c mm relative to the centre).
    #[inline]
    pub fn forward(&self, xyz: [f64; 3]) -> [f64; 3] {
        let [u, v, z] = self.camera.xyz_to_uvd(self.to_crop_camera(xyz));
        let half = self.spec.size as f64 / 2.0;
        [
            (u - self.centre_uv[0]) * self.scale[0] + half,
            (v - self.centre_uv[1]) * self.scale[1] + half,
            z - self.centre[2],
        ]
    }

    /// Crop frame (u_c, v_c px; z_c mm) back to the camera point (mm): the inverse of `forward`.
    #[inline]
    pub fn inverse(&self, [uc, vc, zc]: [f64; 3]) -> [f64; 3] {
        let [u, v] = self.turned_uv(uc, vc);
        self.from_crop_camera(self.camera.uvd_to_xyz([u, v, zc + self.centre[2]]))
    }

    /// The pixel (u, v) of the turned camera's image at crop position (u_c, v_c); the image's
    /// own pixel without a roll.
    #[inline]
    fn turned_uv(&self, uc: f64, vc: f64) -> [f64; 2] {
        let half = self.spec.size as f64 / 2.0;
        [(uc - half) / self.scale[0] + self.centre_uv[0], (vc - half) / self.scale[1] + self.centre_uv[1]]
    }

    /// The image pixel position (u, v) seen at crop position (u_c, v_c), and the factor k that
    /// turns a depth read there (mm) into the turned camera's depth of the same point (k z);
    /// k = 1 without a roll.
    #[inline]
    pub fn image_ray(&self, uc: f64, vc: f64) -> ([f64; 2], f64) {
        let [u, v] = self.turned_uv(uc, vc);
        if self.roll == 0.0 {
            return ([u, v], 1.0);
        }
        let c = &self.camera;
        let d = self.from_crop_camera([(u - c.cx) / c.fx, (v - c.cy) / c.fy, 1.0]);
        ([c.cx + c.fx * d[0] / d[2], c.cy + c.fy * d[1] / d[2]], 1.0 / d[2])
    }

    /// The image pixel position (u, v) seen at crop position (u_c, v_c).
    #[inline]
    pub fn image_uv(&self, uc: f64, vc: f64) -> [f64; 2] {
        self.image_ray(uc, vc).0
    }

    /// The image pixels the crop reads ([`Crop::fill`]: the nearest pixel of each crop pixel's
    /// ray), within a `width x height` image: the bounding box of the rays of its four corner
    /// pixels, the exact extent without a roll (a homography maps the crop's edges to lines).
    pub fn image_box(&self, width: usize, height: usize) -> PixelBox {
        let last = (self.spec.size.max(1) - 1) as f64;
        let corners = [(0.0, 0.0), (last, 0.0), (0.0, last), (last, last)].map(|(i, j)| self.image_uv(i, j));
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for c in corners {
            for k in 0..2 {
                lo[k] = lo[k].min(c[k].round());
                hi[k] = hi[k].max(c[k].round());
            }
        }
        // Rounded positions outside [0, n) read nothing; a box of none where all do.
        let first = |x: f64, n: usize| x.clamp(0.0, n as f64) as usize;
        let end = |x: f64, n: usize| (x + 1.0).clamp(0.0, n as f64) as usize;
        PixelBox {
            u0: first(lo[0], width),
            v0: first(lo[1], height),
            u1: end(hi[0], width),
            v1: end(hi[1], height),
        }
    }

    /// Millimetres spanned by one crop pixel along u at crop depth `zc` (mm relative to the
    /// centre); equals cube/S at the centre's depth.
    #[inline]
    pub fn mm_per_pixel(&self, zc: f64) -> f64 {
        (zc + self.centre[2]) / (self.scale[0] * self.camera.fx.abs())
    }
}

/// The paper's cone background at crop position (u, v) of an S x S crop (mm behind the centre).
#[inline]
pub fn cone_background(u: f64, v: f64, size: usize) -> f32 {
    let h = size as f64 / 2.0;
    (5.0 * ((u - h).powi(2) + (v - h).powi(2)).sqrt() + 100.0) as f32
}

/// An S x S crop: depth relative to the centre (mm) where the cube holds the hand, the cone
/// background elsewhere, a mask of hand pixels, and the transform that made it.
#[derive(Debug, Clone, PartialEq)]
pub struct Crop {
    depth: Vec<f32>,
    hand: Vec<bool>,
    transform: CropTransform,
    /// Per crop column, the source image column (or -1 outside the image); scratch for `fill`.
    cols: Vec<i64>,
}

impl Crop {
    /// Crops `image` with `transform`.
    pub fn new(image: &DepthImage, transform: CropTransform) -> Self {
        let mut crop = Self { depth: Vec::new(), hand: Vec::new(), transform, cols: Vec::new() };
        crop.fill(image, transform);
        crop
    }

    /// Re-crops into this crop's buffers (no allocation once they have the right size).
    pub fn fill(&mut self, image: &DepthImage, transform: CropTransform) {
        let s = transform.spec.size;
        self.transform = transform;
        self.depth.resize(s * s, 0.0);
        self.hand.resize(s * s, false);
        if transform.roll != 0.0 {
            // Each crop pixel reads its own ray: the image's pixel there, its depth in the
            // turned camera.
            let (w, h) = (image.width() as f64, image.height() as f64);
            let pixels = image.pixels();
            self.set_each(|i, j| {
                let ([u, v], k) = transform.image_ray(i as f64, j as f64);
                let (u, v) = (u.round(), v.round());
                if u >= 0.0 && v >= 0.0 && u < w && v < h {
                    (pixels[v as usize * image.width() + u as usize] as f64 * k) as f32
                } else {
                    0.0
                }
            });
            return;
        }
        self.cols.clear();
        self.cols.extend((0..s).map(|i| {
            let u = transform.image_uv(i as f64, 0.0)[0].round();
            if u >= 0.0 && u < image.width() as f64 { u as i64 } else { -1 }
        }));
        let mz = transform.centre[2] as f32;
        let half = (transform.spec.cube_mm / 2.0) as f32;
        for j in 0..s {
            let v = transform.image_uv(0.0, j as f64)[1].round();
            let row = (v >= 0.0 && v < image.height() as f64).then(|| image.row(v as usize));
            let out = &mut self.depth[j * s..(j + 1) * s];
            let mask = &mut self.hand[j * s..(j + 1) * s];
            for i in 0..s {
                let d = match (row, self.cols[i]) {
                    (Some(row), c) if c >= 0 => row[c as usize],
                    _ => 0.0,
                };
                let rel = d - mz;
                if d > 0.0 && rel.abs() <= half {
                    out[i] = rel;
                    mask[i] = true;
                } else {
                    out[i] = cone_background(i as f64, j as f64, s);
                    mask[i] = false;
                }
            }
        }
    }

    /// Sets every pixel from `depth_at(i, j)`, the absolute depth (mm, 0 for none) seen at
    /// crop pixel (i, j): hand where it lies within the cube, the cone background elsewhere.
    fn set_each(&mut self, mut depth_at: impl FnMut(usize, usize) -> f32) {
        let s = self.size();
        let mz = self.transform.centre[2] as f32;
        let half = (self.transform.spec.cube_mm / 2.0) as f32;
        for j in 0..s {
            for i in 0..s {
                let d = depth_at(i, j);
                let rel = d - mz;
                let p = j * s + i;
                self.hand[p] = d > 0.0 && rel.abs() <= half;
                self.depth[p] = if self.hand[p] { rel } else { cone_background(i as f64, j as f64, s) };
            }
        }
    }

    /// The same crop seen by the camera turned by `roll` radians about the ray through its
    /// centre ([`CropTransform::rolled`]), read from this crop's own pixels (nearest): what
    /// lay outside it is background. Uses `spare` as scratch (no allocation once sized).
    pub fn roll_in_place(&mut self, roll: f64, spare: &mut Crop) {
        spare.depth.clone_from(&self.depth);
        spare.hand.clone_from(&self.hand);
        spare.transform = self.transform;
        let from = self.transform;
        self.transform = from.rolled(roll);
        let to = self.transform;
        let (mz, s) = (from.centre[2], self.size());
        self.set_each(|i, j| {
            let [u, v] = to.image_uv(i as f64, j as f64);
            let [uc, vc, _] = from.forward(from.camera.uvd_to_xyz([u, v, mz]));
            match spare.pixel_at(uc, vc) {
                Some(p) if spare.hand[p] => {
                    let q = from.inverse([(p % s) as f64, (p / s) as f64, spare.depth[p] as f64]);
                    to.to_crop_camera(q)[2] as f32
                }
                _ => 0.0,
            }
        });
    }

    /// The side S (pixels).
    pub fn size(&self) -> usize {
        self.transform.spec.size
    }

    /// The transform between camera mm and this crop.
    pub fn transform(&self) -> &CropTransform {
        &self.transform
    }

    /// Depth values, row-major (mm relative to the centre; cone background off the hand).
    pub fn depth(&self) -> &[f32] {
        &self.depth
    }

    /// Mutable depth values (for augmentation and synthetic edits).
    pub fn depth_mut(&mut self) -> &mut [f32] {
        &mut self.depth
    }

    /// Hand mask, row-major: true where the value is hand surface, false on the background.
    pub fn hand_mask(&self) -> &[bool] {
        &self.hand
    }

    /// Mutable hand mask.
    pub fn hand_mask_mut(&mut self) -> &mut [bool] {
        &mut self.hand
    }

    /// The crop pixel nearest to (u_c, v_c), or `None` outside the crop.
    #[inline]
    pub fn pixel_at(&self, uc: f64, vc: f64) -> Option<usize> {
        let (i, j) = (uc.round(), vc.round());
        let s = self.size() as f64;
        (i >= 0.0 && j >= 0.0 && i < s && j < s).then(|| j as usize * self.size() + i as usize)
    }

    /// The value I(u_c, v_c) at the nearest crop pixel; outside the crop, the cone background.
    #[inline]
    pub fn sample(&self, uc: f64, vc: f64) -> f32 {
        match self.pixel_at(uc, vc) {
            Some(p) => self.depth[p],
            None => cone_background(uc, vc, self.size()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const CAMERAS: [CameraIntrinsics; 3] =
        [CameraIntrinsics::NYU, CameraIntrinsics::ICVL, CameraIntrinsics::MSRA];

    #[test]
    fn centre_maps_to_crop_centre_and_cube_to_edges() {
        let t = CropTransform::new(CameraIntrinsics::NYU, [-40.0, 25.0, 700.0], CropSpec::default()).unwrap();
        let c = t.forward([-40.0, 25.0, 700.0]);
        assert!((c[0] - 96.0).abs() < 1e-9 && (c[1] - 96.0).abs() < 1e-9 && c[2] == 0.0);
        // A point half a cube to the side, at the centre's depth, lands on the crop's edge.
        let e = t.forward([-40.0 + 150.0, 25.0, 700.0]);
        assert!((e[0] - 192.0).abs() < 1e-9, "{e:?}");
        assert!((t.mm_per_pixel(0.0) - 300.0 / 192.0).abs() < 1e-12);
    }

    /// The crop reads nothing outside its image box: a frame blanked outside the box crops to
    /// the same crop, rolled or not. Without a roll the box is tight: blanking one more row or
    /// column on any side changes the crop.
    #[test]
    fn a_crop_reads_only_its_image_box() {
        let (w, h) = (640, 480);
        // Depths that differ from pixel to pixel and lie inside every cube below.
        let img = DepthImage::from_mm(w, h, (0..w * h).map(|i| 600.0 + (i % 97) as f32).collect());
        let blank_outside = |b: PixelBox| {
            let mut out = img.clone();
            for v in 0..h {
                for u in 0..w {
                    if !((b.u0..b.u1).contains(&u) && (b.v0..b.v1).contains(&v)) {
                        out.pixels_mut()[v * w + u] = 0.0;
                    }
                }
            }
            out
        };
        let spec = CropSpec { cube_mm: 250.0, size: 48 };
        for (centre, roll) in
            [([10.0, -20.0, 650.0], 0.0), ([-120.0, 60.0, 620.0], 0.0), ([40.0, 5.0, 640.0], 0.7)]
        {
            let t = CropTransform::new(CameraIntrinsics::NYU, centre, spec).unwrap().rolled(roll);
            let b = t.image_box(w, h);
            assert!(!b.is_empty() && b.u1 <= w && b.v1 <= h, "{b:?}");
            let whole = Crop::new(&img, t);
            assert_eq!(
                Crop::new(&blank_outside(b), t).depth(),
                whole.depth(),
                "centre {centre:?}, roll {roll}"
            );
            if roll == 0.0 {
                let shrunk = [
                    PixelBox { u0: b.u0 + 1, ..b },
                    PixelBox { v0: b.v0 + 1, ..b },
                    PixelBox { u1: b.u1 - 1, ..b },
                    PixelBox { v1: b.v1 - 1, ..b },
                ];
                for s in shrunk {
                    assert_ne!(Crop::new(&blank_outside(s), t).depth(), whole.depth(), "{s:?} is enough");
                }
            }
        }
        // A centre beside the image: its box is clipped to the image.
        let t = CropTransform::new(CameraIntrinsics::NYU, [-400.0, 0.0, 600.0], spec).unwrap();
        let b = t.image_box(w, h);
        assert!(b.u0 == 0 && b.u1 < 60, "{b:?}");
    }

    #[test]
    fn crops_a_plane_to_zero_mean_with_cone_outside() {
        let cam = CameraIntrinsics::MSRA;
        let mut img = DepthImage::zeros(320, 240);
        // A 400 mm plane covering the middle of the image.
        for v in 80..160 {
            for u in 110..210 {
                img.pixels_mut()[v * 320 + u] = 400.0;
            }
        }
        let t = CropTransform::new(cam, [0.0, 0.0, 410.0], CropSpec { cube_mm: 200.0, size: 64 }).unwrap();
        let crop = Crop::new(&img, t);
        assert_eq!(crop.sample(32.0, 32.0), -10.0);
        assert!(crop.hand_mask()[32 * 64 + 32]);
        assert_eq!(crop.sample(0.0, 0.0), cone_background(0.0, 0.0, 64));
        assert!(!crop.hand_mask()[0]);
        assert_eq!(crop.sample(-5.0, 200.0), cone_background(-5.0, 200.0, 64));
    }

    #[test]
    fn rejects_a_centre_without_depth() {
        let e = CropTransform::new(CameraIntrinsics::NYU, [0.0, 0.0, 0.0], CropSpec::default());
        assert!(e.is_err());
        assert!(
            CropTransform::new(CameraIntrinsics::NYU, [f64::NAN, 0.0, 500.0], CropSpec::default()).is_err()
        );
    }

    proptest! {
        #[test]
        fn inverse_undoes_forward(
            cam in 0usize..3,
            centre in (-200.0f64..200.0, -200.0f64..200.0, 200.0f64..1500.0),
            offset in (-300.0f64..300.0, -300.0f64..300.0, -190.0f64..300.0),
            cube in 100.0f64..500.0,
            size in 16usize..256,
        ) {
            let c = [centre.0, centre.1, centre.2];
            let t = CropTransform::new(CAMERAS[cam], c, CropSpec { cube_mm: cube, size }).unwrap();
            let j = [c[0] + offset.0, c[1] + offset.1, c[2] + offset.2];
            let back = t.inverse(t.forward(j));
            for k in 0..3 {
                prop_assert!((back[k] - j[k]).abs() < 1e-3, "{back:?} vs {j:?}");
            }
        }
    }
}
