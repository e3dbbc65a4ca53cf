//! Depth cameras as models: what each kind of sensor makes of the exact z-buffer. One model per
//! principle, each with the camera it is usually met with (intrinsics, image size, depth unit):
//!
//! - **Kinect v1 structured light** (NYU's camera): depth from the disparity of a projected
//!   pattern, baseline 75 mm; the disparity is noisy and quantised to 1/8 pixel, so depth steps
//!   grow with the square of the depth; pixels the projector cannot light (beside a depth edge,
//!   on the projector's side of the farther surface) have no reading; the correlation window
//!   smooths depth within a surface.
//! - **Time of flight** (the Azure Kinect class, narrow mode): depth from the phase of reflected
//!   light; pixels across a depth edge mix near and far returns (flying pixels); range noise of
//!   about a millimetre plus 0.1 % of the depth.
//! - **Coded light** (the RealSense SR300/SR305 class, HANDS2017's camera): short range, depth in
//!   1/8 mm units; holes along depth edges and on thin structures such as fingers.
//! - **Active stereo** (the RealSense D4xx class): two cameras 50 mm apart, depth in 1 mm
//!   units; sub-pixel disparity noise (depth noise growing with the square of the depth); the
//!   band beside a depth edge that only one camera sees has no reading; holes on thin
//!   structures.
//!
//! Each acts on the frame in place (mm, 0 = no reading), drawing its randomness from the
//! sample's stream; the labels are not touched.

use handtree_core::rounding::round_half_away;
use handtree_core::{CameraIntrinsics, DepthImage, PixelBox, Rng};
use serde::{Deserialize, Serialize};

/// A depth camera by the principle it measures with. One list: [`SensorModel::ALL`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SensorModel {
    /// Kinect v1 structured light (NYU's camera).
    KinectV1,
    /// Time of flight (Azure Kinect class).
    TimeOfFlight,
    /// Coded light (RealSense SR300/SR305 class).
    CodedLight,
    /// Active stereo (RealSense D4xx class).
    ActiveStereo,
}

/// Where a depth edge starts: neighbours whose depths differ by more than this (mm).
const EDGE_MM: f32 = 40.0;

impl SensorModel {
    /// Every model.
    pub const ALL: [SensorModel; 4] = [
        SensorModel::KinectV1,
        SensorModel::TimeOfFlight,
        SensorModel::CodedLight,
        SensorModel::ActiveStereo,
    ];

    /// The model's name on the command line and in files.
    pub fn name(self) -> &'static str {
        match self {
            SensorModel::KinectV1 => "kinect_v1",
            SensorModel::TimeOfFlight => "time_of_flight",
            SensorModel::CodedLight => "coded_light",
            SensorModel::ActiveStereo => "active_stereo",
        }
    }

    /// The camera the model is usually met with, in NYU's label convention (y up, so `fy` is
    /// negative), and its image size (pixels).
    pub fn camera(self) -> (CameraIntrinsics, usize, usize) {
        match self {
            SensorModel::KinectV1 => (CameraIntrinsics::NYU, 640, 480),
            SensorModel::TimeOfFlight => {
                (CameraIntrinsics { fx: 504.0, fy: -504.0, cx: 320.0, cy: 288.0 }, 640, 576)
            }
            // HANDS2017's SR300 intrinsics.
            SensorModel::CodedLight => (
                CameraIntrinsics { fy: -CameraIntrinsics::HANDS2017.fy, ..CameraIntrinsics::HANDS2017 },
                640,
                480,
            ),
            SensorModel::ActiveStereo => {
                (CameraIntrinsics { fx: 383.0, fy: -383.0, cx: 320.0, cy: 240.0 }, 640, 480)
            }
        }
    }

    /// The farthest (pixels) any model's effect reads from the pixel it changes, along a row
    /// or a column, shadows aside: the 3x3 smoothing, the edge tests, two passes of edge holes.
    /// A frame rendered only in part is rendered this much wider, so that the part is exact.
    pub const REACH_PX: usize = 4;

    /// Whether the model drops readings in the emitter's shadow ([`SensorModel::apply`]): each
    /// depends on every pixel before it in its row.
    pub fn casts_shadows(self) -> bool {
        matches!(self, SensorModel::KinectV1 | SensorModel::ActiveStereo)
    }

    /// Millimetres per raw depth unit of the camera's frames.
    pub fn depth_unit_mm(self) -> f64 {
        match self {
            SensorModel::CodedLight => 0.125,
            _ => 1.0,
        }
    }

    /// Applies the model to `image` inside `area` (the drawn box), with focal length `focal`
    /// (pixels) of the camera it was rendered with; `scratch` holds the copy of the box that
    /// the effects reading neighbours read (no allocation once it has the image's size).
    pub fn apply(
        self,
        image: &mut DepthImage,
        area: PixelBox,
        focal: f64,
        rng: &mut Rng,
        scratch: &mut Vec<f32>,
    ) {
        match self {
            SensorModel::KinectV1 => {
                let baseline_focal = 75.0 * focal;
                shadow(image, area, baseline_focal);
                smooth(image, area, scratch);
                disparity_noise(image, area, baseline_focal, 0.07, Some(8.0), rng);
                quantise(image, area, 1.0);
            }
            SensorModel::TimeOfFlight => {
                flying_pixels(image, area, 0.5, rng, scratch);
                range_noise(image, area, 1.0, 0.001, rng);
                quantise(image, area, 1.0);
            }
            SensorModel::CodedLight => {
                edge_holes(image, area, 0.6, 2, rng, scratch);
                range_noise(image, area, 0.6, 0.0015, rng);
                quantise(image, area, 0.125);
            }
            SensorModel::ActiveStereo => {
                let baseline_focal = 50.0 * focal;
                shadow(image, area, baseline_focal);
                edge_holes(image, area, 0.4, 1, rng, scratch);
                disparity_noise(image, area, baseline_focal, 0.08, None, rng);
                quantise(image, area, 1.0);
            }
        }
    }
}

impl std::str::FromStr for SensorModel {
    type Err = handtree_core::UnknownName;
    /// A name as [`SensorModel::name`] gives it (`-` may stand for `_`).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        handtree_core::parse_named(&s.replace('-', "_"), &Self::ALL, SensorModel::name, "sensor model")
    }
}

/// Every reading inside `area`, row by row, with its index.
fn rows(area: PixelBox, width: usize) -> impl Iterator<Item = (usize, std::ops::Range<usize>)> {
    (area.v0..area.v1).map(move |v| (v, v * width + area.u0..v * width + area.u1))
}

/// Copies `area` of `image`, and the pixels around it, into `copy` at their places in the image
/// (`copy` takes the image's size once; what lies farther from the box is left as it was):
/// what an effect that reads neighbours reads while it changes the image.
fn snapshot(image: &DepthImage, area: PixelBox, copy: &mut Vec<f32>) {
    let (w, h) = (image.width(), image.height());
    copy.resize(w * h, 0.0);
    let around = area.widened(1, PixelBox::whole(w, h));
    let px = image.pixels();
    for (_, row) in rows(around, w) {
        copy[row.clone()].copy_from_slice(&px[row]);
    }
}

/// Readings the emitter (or the second camera) cannot see: scanning each row from the side of
/// the emitter, a pixel whose disparity (`baseline_focal / z`, pixels) falls below that of a
/// pixel nearer the emitter by more than their distance is occluded from it.
fn shadow(image: &mut DepthImage, area: PixelBox, baseline_focal: f64) {
    let w = image.width();
    let px = image.pixels_mut();
    for (_, row) in rows(area, w) {
        let mut reach = f64::NEG_INFINITY; // max over earlier pixels of disparity + column
        for (k, i) in row.enumerate() {
            let z = px[i];
            if z <= 0.0 {
                continue;
            }
            let disparity = baseline_focal / z as f64;
            if reach > disparity + k as f64 + 0.5 {
                px[i] = 0.0;
            } else {
                reach = reach.max(disparity + k as f64);
            }
        }
    }
}

/// The correlation window's smoothing: each reading becomes the mean of its 3x3 neighbours on
/// the same surface (within [`EDGE_MM`]). Reads a copy of the rows it needs, in place.
fn smooth(image: &mut DepthImage, area: PixelBox, src: &mut Vec<f32>) {
    let (w, h) = (image.width(), image.height());
    snapshot(image, area, src);
    let px = image.pixels_mut();
    for v in area.v0.max(1)..area.v1.min(h - 1) {
        for u in area.u0.max(1)..area.u1.min(w - 1) {
            let z = src[v * w + u];
            if z <= 0.0 {
                continue;
            }
            let (mut sum, mut n) = (0.0f32, 0.0f32);
            for dv in [-1i64, 0, 1] {
                for du in [-1i64, 0, 1] {
                    let q = src[(v as i64 + dv) as usize * w + (u as i64 + du) as usize];
                    if q > 0.0 && (q - z).abs() <= EDGE_MM {
                        sum += q;
                        n += 1.0;
                    }
                }
            }
            px[v * w + u] = sum / n;
        }
    }
}

/// Gaussian noise of `sigma_px` on the disparity, and its quantisation to 1/`steps` pixel.
fn disparity_noise(
    image: &mut DepthImage,
    area: PixelBox,
    baseline_focal: f64,
    sigma_px: f64,
    steps: Option<f64>,
    rng: &mut Rng,
) {
    let w = image.width();
    let px = image.pixels_mut();
    for (_, row) in rows(area, w) {
        for z in &mut px[row] {
            if *z <= 0.0 {
                continue;
            }
            let mut d = baseline_focal / *z as f64 + sigma_px * rng.normal();
            if let Some(s) = steps {
                d = (d * s).round() / s;
            }
            *z = if d > 0.0 { (baseline_focal / d) as f32 } else { 0.0 };
        }
    }
}

/// Range noise: `base_mm` plus `relative` of the depth (standard deviation).
fn range_noise(image: &mut DepthImage, area: PixelBox, base_mm: f64, relative: f64, rng: &mut Rng) {
    let w = image.width();
    let px = image.pixels_mut();
    for (_, row) in rows(area, w) {
        for z in &mut px[row] {
            if *z > 0.0 {
                let sigma = base_mm + relative * *z as f64;
                *z = (*z as f64 + sigma * rng.normal()).max(1.0) as f32;
            }
        }
    }
}

/// Rounds readings to the depth unit (mm).
fn quantise(image: &mut DepthImage, area: PixelBox, unit_mm: f32) {
    let w = image.width();
    let px = image.pixels_mut();
    for (_, row) in rows(area, w) {
        for z in &mut px[row] {
            if *z > 0.0 {
                *z = round_half_away(*z / unit_mm) * unit_mm;
            }
        }
    }
}

/// Whether pixel `i` (at u, v) has a neighbour across a depth edge or without a reading.
fn at_edge(px: &[f32], w: usize, h: usize, u: usize, v: usize) -> Option<f32> {
    let z = px[v * w + u];
    let mut other = None;
    for (du, dv) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
        let (x, y) = (u as i64 + du, v as i64 + dv);
        if x < 0 || y < 0 || x >= w as i64 || y >= h as i64 {
            continue;
        }
        let q = px[y as usize * w + x as usize];
        if q <= 0.0 || (q - z).abs() > EDGE_MM {
            other = Some(q);
        }
    }
    other
}

/// Time of flight's mixed returns: with probability `p`, a reading on a depth edge takes a depth
/// between its own and its neighbour's across the edge (a flying pixel).
fn flying_pixels(image: &mut DepthImage, area: PixelBox, p: f64, rng: &mut Rng, src: &mut Vec<f32>) {
    let (w, h) = (image.width(), image.height());
    snapshot(image, area, src);
    let px = image.pixels_mut();
    for (v, row) in rows(area, w) {
        for i in row {
            let z = src[i];
            if z <= 0.0 {
                continue;
            }
            if let Some(other) = at_edge(src, w, h, i % w, v)
                && other > 0.0
                && rng.chance(p)
            {
                let t = rng.unit() as f32;
                px[i] = z + t * (other - z);
            }
        }
    }
}

/// Holes along depth edges: each reading within `width` pixels of an edge (or of a pixel with
/// no reading) is dropped with probability `p`; thin structures, all edge, lose most of theirs.
fn edge_holes(
    image: &mut DepthImage,
    area: PixelBox,
    p: f64,
    width: usize,
    rng: &mut Rng,
    src: &mut Vec<f32>,
) {
    let (w, h) = (image.width(), image.height());
    for _ in 0..width {
        snapshot(image, area, src);
        let px = image.pixels_mut();
        for (v, row) in rows(area, w) {
            for i in row {
                if src[i] > 0.0 && at_edge(src, w, h, i % w, v).is_some() && rng.chance(p) {
                    px[i] = 0.0;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 40 mm bar at 600 mm in front of a wall at 900 mm.
    fn bar() -> (DepthImage, PixelBox) {
        let (w, h) = (120, 60);
        let mut img = DepthImage::from_mm(w, h, vec![900.0; w * h]);
        for v in 0..h {
            for u in 50..70 {
                img.pixels_mut()[v * w + u] = 600.0;
            }
        }
        (img, PixelBox { u0: 0, v0: 0, u1: w, v1: h })
    }

    /// Structured light shadows the wall just beyond the bar, on the side away from the emitter,
    /// by the disparity difference (75 mm x 580 px x (1/600 - 1/900) = 24 px); nothing before it.
    #[test]
    fn the_emitter_casts_a_shadow_of_the_disparity_difference() {
        let (mut img, area) = bar();
        shadow(&mut img, area, 75.0 * 580.0);
        let row: Vec<f32> = (0..120).map(|u| img.at(u, 30)).collect();
        let dark: Vec<usize> = (0..120).filter(|&u| row[u] == 0.0).collect();
        assert!(row[..50].iter().all(|&z| z == 900.0));
        assert!(row[50..70].iter().all(|&z| z == 600.0));
        assert_eq!(dark.first(), Some(&70));
        let expected = 75.0 * 580.0 * (1.0 / 600.0 - 1.0 / 900.0);
        assert!((dark.len() as f64 - expected).abs() <= 2.0, "{} px vs {expected}", dark.len());
    }

    /// Kinect v1's depth steps at 600 mm: 1/8 px of disparity is about 1 mm there, 4 mm at
    /// 1200 mm; every model keeps most of a flat wall's readings and only its own unit.
    #[test]
    fn each_model_keeps_a_wall_and_its_units() {
        for model in SensorModel::ALL {
            let (mut img, area) = bar();
            let mut rng = Rng::stream(1, 0);
            model.apply(&mut img, area, model.camera().0.fx, &mut rng, &mut Vec::new());
            let read = img.pixels().iter().filter(|&&z| z > 0.0).count();
            assert!(read > img.pixels().len() * 6 / 10, "{model:?}: {read}");
            let unit = model.depth_unit_mm() as f32;
            assert!(
                img.pixels().iter().all(|&z| ((z / unit) - (z / unit).round()).abs() < 1e-3),
                "{model:?}"
            );
            let wall: Vec<f32> = img.pixels().iter().copied().filter(|&z| z > 850.0).collect();
            let mean = wall.iter().sum::<f32>() / wall.len() as f32;
            assert!((mean - 900.0).abs() < 3.0, "{model:?}: wall at {mean}");
        }
        assert_eq!("time-of-flight".parse::<SensorModel>().unwrap(), SensorModel::TimeOfFlight);
        let e = "lidar".parse::<SensorModel>().unwrap_err().to_string();
        assert!(e.contains("kinect_v1"), "{e}");
    }

    /// Time of flight puts flying pixels between the bar and the wall; coded light opens holes
    /// along the bar's edges.
    #[test]
    fn edges_fly_or_break_by_model() {
        let (mut img, area) = bar();
        flying_pixels(&mut img, area, 1.0, &mut Rng::stream(2, 0), &mut Vec::new());
        assert!(img.pixels().iter().any(|&z| z > 610.0 && z < 890.0));
        let (mut img, area) = bar();
        edge_holes(&mut img, area, 1.0, 2, &mut Rng::stream(2, 0), &mut Vec::new());
        assert!((0..60).all(|v| img.at(50, v) == 0.0 && img.at(51, v) == 0.0 && img.at(69, v) == 0.0));
        assert!((0..60).all(|v| img.at(60, v) == 600.0));
    }
}
