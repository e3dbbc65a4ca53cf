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

/// A rectangle of an image's pixels, [u0, u1) x [v0, v1) (columns, rows): the part of a frame
/// that is drawn, read or needed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PixelBox {
    /// First column.
    pub u0: usize,
    /// First row.
    pub v0: usize,
    /// One past the last column.
    pub u1: usize,
    /// One past the last row.
    pub v1: usize,
}

impl PixelBox {
    /// The whole of a `width x height` image.
    pub fn whole(width: usize, height: usize) -> Self {
        Self { u0: 0, v0: 0, u1: width, v1: height }
    }

    /// Whether the box holds no pixel.
    pub fn is_empty(&self) -> bool {
        self.u0 >= self.u1 || self.v0 >= self.v1
    }

    /// The smallest box holding both.
    pub fn union(self, other: PixelBox) -> PixelBox {
        PixelBox {
            u0: self.u0.min(other.u0),
            v0: self.v0.min(other.v0),
            u1: self.u1.max(other.u1),
            v1: self.v1.max(other.v1),
        }
    }

    /// The pixels in both (empty, with `u0 >= u1` or `v0 >= v1`, where they do not meet).
    pub fn intersect(self, other: PixelBox) -> PixelBox {
        PixelBox {
            u0: self.u0.max(other.u0),
            v0: self.v0.max(other.v0),
            u1: self.u1.min(other.u1),
            v1: self.v1.min(other.v1),
        }
    }

    /// The box grown by `margin` pixels on every side, within `bounds` (an empty box stays
    /// empty).
    pub fn widened(self, margin: usize, bounds: PixelBox) -> PixelBox {
        if self.is_empty() {
            return self;
        }
        PixelBox {
            u0: self.u0.saturating_sub(margin),
            v0: self.v0.saturating_sub(margin),
            u1: self.u1 + margin,
            v1: self.v1 + margin,
        }
        .intersect(bounds)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boxes_meet_join_and_grow_within_their_bounds() {
        let image = PixelBox::whole(640, 480);
        let a = PixelBox { u0: 10, v0: 20, u1: 50, v1: 60 };
        let b = PixelBox { u0: 40, v0: 0, u1: 100, v1: 30 };
        assert_eq!(a.intersect(b), PixelBox { u0: 40, v0: 20, u1: 50, v1: 30 });
        assert_eq!(a.union(b), PixelBox { u0: 10, v0: 0, u1: 100, v1: 60 });
        assert!(a.intersect(PixelBox { u0: 60, v0: 0, u1: 70, v1: 10 }).is_empty());
        assert_eq!(a.widened(4, image), PixelBox { u0: 6, v0: 16, u1: 54, v1: 64 });
        assert_eq!(b.widened(8, image), PixelBox { u0: 32, v0: 0, u1: 108, v1: 38 }, "clipped at the top");
        assert_eq!(PixelBox { u0: 630, v0: 470, u1: 640, v1: 480 }.widened(20, image).u1, 640);
        assert!(PixelBox::default().widened(4, image).is_empty(), "nothing stays nothing");
    }
}
