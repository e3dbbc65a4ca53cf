//! Pinhole camera intrinsics and the uvd <-> xyz conversion used throughout the field.
//!
//! u, v are pixels; d and x, y, z are millimetres in the camera frame. A negative `fy` gives the
//! y-up convention of NYU's evaluation scripts; the sign never changes a 3D error.

/// Pinhole intrinsics: focal lengths and principal point, in pixels.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraIntrinsics {
    /// Focal length along u (pixels).
    pub fx: f64,
    /// Focal length along v (pixels); negative for a y-up camera frame.
    pub fy: f64,
    /// Principal point u (pixels).
    pub cx: f64,
    /// Principal point v (pixels).
    pub cy: f64,
}

impl CameraIntrinsics {
    /// NYU as the field's evaluation scripts convert it (rounded, y up).
    pub const NYU_EVAL: Self = Self { fx: 588.03, fy: -587.07, cx: 320.0, cy: 240.0 };
    /// NYU's Kinect as documented by the dataset (y up), for reading and cropping frames.
    pub const NYU: Self = Self { fx: 588.036865, fy: -587.075073, cx: 320.0, cy: 240.0 };
    /// ICVL (Intel Creative, 320x240).
    pub const ICVL: Self = Self { fx: 240.99, fy: 240.96, cx: 160.0, cy: 120.0 };
    /// MSRA 2015 (320x240).
    pub const MSRA: Self = Self { fx: 241.42, fy: 241.42, cx: 160.0, cy: 120.0 };
    /// HANDS2017 (BigHand2.2M's Intel RealSense SR300, 640x480), as the challenge gives it; its
    /// xyz labels have y down.
    pub const HANDS2017: Self = Self { fx: 475.065948, fy: 475.065857, cx: 315.944855, cy: 245.287079 };

    /// The same camera in the convention handtree's networks predict in: y up (negative `fy`),
    /// as NYU's and MSRA's labels are. Pixels and depths (uvd) map to the same points' x and z;
    /// only y changes sign where `fy` was positive (ICVL, HANDS2017, a camera's own intrinsics).
    pub fn y_up(self) -> Self {
        Self { fy: -self.fy.abs(), ..self }
    }

    /// Whether `fy` is positive (y down): labels in this camera flip their y in [`Self::y_up`].
    pub fn is_y_down(&self) -> bool {
        self.fy > 0.0
    }

    /// Pixel + depth (u px, v px, d mm) to camera coordinates (x, y, z mm).
    #[inline]
    pub fn uvd_to_xyz(&self, [u, v, d]: [f64; 3]) -> [f64; 3] {
        [(u - self.cx) * d / self.fx, (v - self.cy) * d / self.fy, d]
    }

    /// Camera coordinates (x, y, z mm) to pixel + depth (u px, v px, d mm). `z` must be non-zero.
    #[inline]
    pub fn xyz_to_uvd(&self, [x, y, z]: [f64; 3]) -> [f64; 3] {
        [x * self.fx / z + self.cx, y * self.fy / z + self.cy, z]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn principal_point_maps_to_optical_axis() {
        let xyz = CameraIntrinsics::NYU_EVAL.uvd_to_xyz([320.0, 240.0, 700.0]);
        assert_eq!(xyz, [0.0, 0.0, 700.0]);
    }

    #[test]
    fn nyu_is_y_up() {
        // A pixel above the principal point (smaller v) has positive y in NYU's frame.
        let [_, y, _] = CameraIntrinsics::NYU.uvd_to_xyz([320.0, 100.0, 500.0]);
        assert!(y > 0.0);
        let [_, y, _] = CameraIntrinsics::ICVL.uvd_to_xyz([160.0, 20.0, 500.0]);
        assert!(y < 0.0);
    }

    proptest! {
        #[test]
        fn round_trip(u in 0.0f64..640.0, v in 0.0f64..480.0, d in 100.0f64..3000.0) {
            for cam in [CameraIntrinsics::NYU, CameraIntrinsics::ICVL, CameraIntrinsics::MSRA] {
                let back = cam.xyz_to_uvd(cam.uvd_to_xyz([u, v, d]));
                prop_assert!((back[0] - u).abs() < 1e-9 && (back[1] - v).abs() < 1e-9);
                prop_assert_eq!(back[2], d);
            }
        }
    }
}
