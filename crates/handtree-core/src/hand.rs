//! Which hand a frame shows, and the mirror that makes a left hand a right one.
//!
//! The networks learn right hands, as every dataset they are scored on labels them (NYU, ICVL,
//! MSRA, HANDS2017). A single depth frame hardly tells the two apart: a mirrored hand seen from
//! the front is nearly a hand seen from the back, so a network trained on both chiralities
//! confuses them (measured in docs/real.md: real right hands predicted with the thumb where the
//! pinky is). A left hand is therefore predicted as the right hand of the frame mirrored left to
//! right, and its joints mirrored back: column `u` of a `W`-wide frame becomes `W - 1 - u`, the
//! camera's `cx` becomes `W - 1 - cx`, and a camera point (x, y, z) mm becomes (-x, y, z). The
//! mirrored frame is then exactly the image of the mirrored scene: nothing is approximated.

use std::fmt;
use std::str::FromStr;

use crate::camera::CameraIntrinsics;
use crate::depth_image::DepthImage;
use crate::names::{UnknownName, parse_named};

/// The hand in the frames. One list: [`Hand::ALL`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash)]
pub enum Hand {
    /// A right hand: predicted as it is.
    #[default]
    Right,
    /// A left hand: predicted as the right hand of the mirrored frame.
    Left,
}

impl Hand {
    /// Every hand, in the order the CLI lists them.
    pub const ALL: [Hand; 2] = [Hand::Right, Hand::Left];

    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Hand::Right => "right",
            Hand::Left => "left",
        }
    }
}

impl fmt::Display for Hand {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Hand {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        parse_named(s, &Self::ALL, Self::name, "hand")
    }
}

/// The left-right mirror of frames `width` pixels wide, and of the points they show.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mirror {
    width: usize,
}

impl Mirror {
    /// The mirror of frames `width` pixels wide.
    pub fn new(width: usize) -> Self {
        Self { width }
    }

    /// Writes `depth` mirrored left to right into `out` (resized to it; no allocation once it
    /// has the size).
    pub fn depth_into(&self, depth: &DepthImage, out: &mut DepthImage) {
        out.reset(depth.width(), depth.height());
        let w = depth.width();
        for v in 0..depth.height() {
            let row = depth.row(v);
            let dst = &mut out.pixels_mut()[v * w..(v + 1) * w];
            for (d, s) in dst.iter_mut().zip(row.iter().rev()) {
                *d = *s;
            }
        }
    }

    /// The camera that sees the mirrored scene in the mirrored frame: `cx` becomes `W - 1 - cx`.
    pub fn camera(&self, camera: &CameraIntrinsics) -> CameraIntrinsics {
        CameraIntrinsics { cx: (self.width as f64 - 1.0) - camera.cx, ..*camera }
    }

    /// A camera point (mm) and its mirror image: x changes sign (the mirror is its own inverse).
    #[inline]
    pub fn point(&self, [x, y, z]: [f64; 3]) -> [f64; 3] {
        [-x, y, z]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mirrored_frame_is_the_image_of_the_mirrored_scene() {
        let camera = CameraIntrinsics::HANDS2017.y_up();
        let (w, h) = (640, 480);
        let mirror = Mirror::new(w);
        let mirrored_camera = mirror.camera(&camera);
        let mut depth = DepthImage::zeros(w, h);
        let p = [-61.0, 37.0, 612.0];
        let [u, v, d] = camera.xyz_to_uvd(p);
        let (u, v) = (u.round() as usize, v.round() as usize);
        depth.pixels_mut()[v * w + u] = d as f32;
        let mut out = DepthImage::zeros(1, 1);
        mirror.depth_into(&depth, &mut out);
        // The mirrored point projects, in the mirrored camera, to the mirrored pixel.
        let [mu, mv, md] = mirrored_camera.xyz_to_uvd(mirror.point(p));
        assert!((mu - (w - 1 - u) as f64).abs() < 0.5 + 1e-9 && (mv - v as f64).abs() < 0.5, "{mu} {mv}");
        assert_eq!(out.at(w - 1 - u, v), md as f32);
        assert_eq!(out.pixels().iter().filter(|&&x| x > 0.0).count(), 1);
        // And back: a point read from the mirrored frame is the mirror of the original one.
        let back = mirror.point(mirrored_camera.uvd_to_xyz([(w - 1 - u) as f64, v as f64, d]));
        let direct = camera.uvd_to_xyz([u as f64, v as f64, d]);
        assert!((0..3).all(|k| (back[k] - direct[k]).abs() < 1e-9), "{back:?} vs {direct:?}");
        assert_eq!("left".parse::<Hand>(), Ok(Hand::Left));
        assert!("both".parse::<Hand>().unwrap_err().to_string().contains("right, left"));
    }
}
