//! A depth frame: millimetres per pixel, 0 where the sensor has no reading.

/// A row-major depth image in mm (f32); 0 means "no reading".
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    width: usize,
    height: usize,
    mm: Vec<f32>,
}

impl DepthImage {
    /// An image of `width x height` with no readings.
    pub fn zeros(width: usize, height: usize) -> Self {
        Self { width, height, mm: vec![0.0; width * height] }
    }

    /// An image from row-major depths in mm. Panics if `mm.len() != width * height`
    /// (a programming error: readers validate sizes before building images).
    pub fn from_mm(width: usize, height: usize, mm: Vec<f32>) -> Self {
        assert_eq!(mm.len(), width * height, "depth buffer must be width x height");
        Self { width, height, mm }
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Depth at column `u`, row `v` (mm; 0 = no reading). Panics outside the image.
    #[inline]
    pub fn at(&self, u: usize, v: usize) -> f32 {
        self.mm[v * self.width + u]
    }

    /// Depth at integer pixel (u, v), or `None` outside the image.
    #[inline]
    pub fn get(&self, u: i64, v: i64) -> Option<f32> {
        (u >= 0 && v >= 0 && (u as usize) < self.width && (v as usize) < self.height)
            .then(|| self.mm[v as usize * self.width + u as usize])
    }

    /// All depths, row-major (mm).
    pub fn pixels(&self) -> &[f32] {
        &self.mm
    }

    /// All depths, row-major, mutable (mm).
    pub fn pixels_mut(&mut self) -> &mut [f32] {
        &mut self.mm
    }

    /// Row `v` (mm).
    pub fn row(&self, v: usize) -> &[f32] {
        &self.mm[v * self.width..(v + 1) * self.width]
    }

    /// Resizes to `width x height` and clears to "no reading", reusing the allocation.
    pub fn reset(&mut self, width: usize, height: usize) {
        self.width = width;
        self.height = height;
        self.mm.clear();
        self.mm.resize(width * height, 0.0);
    }
}
