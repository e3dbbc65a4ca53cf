//! Pictures a person looks at: a crop's depth in grey with skeletons drawn on it (ground truth
//! and predictions), and contact sheets of many such tiles. Joints are coloured by finger.

use ab_glyph::{FontRef, PxScale};
use handtree_core::{Crop, Finger, JointLayout};
use image::{Rgb, RgbImage};
use imageproc::drawing::{
    draw_filled_circle_mut, draw_hollow_circle_mut, draw_line_segment_mut, draw_text_mut,
};

/// Colour of a finger's joints and bones (thumb red, index orange, middle green, ring blue,
/// pinky violet; wrist and palm white).
pub fn finger_colour(finger: Option<Finger>) -> Rgb<u8> {
    match finger {
        Some(Finger::Thumb) => Rgb([230, 60, 50]),
        Some(Finger::Index) => Rgb([250, 160, 30]),
        Some(Finger::Middle) => Rgb([60, 200, 80]),
        Some(Finger::Ring) => Rgb([50, 140, 240]),
        Some(Finger::Pinky) => Rgb([190, 90, 230]),
        None => Rgb([245, 245, 245]),
    }
}

/// A 2D skeleton in crop pixels: joint positions, bones between them, and each joint's finger.
#[derive(Debug, Clone, Copy)]
pub struct Skeleton2d<'a> {
    /// Joint positions (u, v) in crop pixels.
    pub points: &'a [[f64; 2]],
    /// Bones as pairs of joint indices.
    pub bones: &'a [(usize, usize)],
    /// The finger of each joint.
    pub fingers: &'a [Option<Finger>],
}

/// How a skeleton is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Style {
    /// Filled joints and solid bones (ground truth).
    Solid,
    /// Hollow joints and thin bones (a prediction over the ground truth).
    Hollow,
}

/// The crop's depth as an RGB picture `scale` times larger: hand pixels in grey (nearer is
/// brighter, over the cube's depth range `±half_depth_mm`), background in dark blue.
pub fn crop_picture(depth: &[f32], hand: &[bool], size: usize, half_depth_mm: f32, scale: u32) -> RgbImage {
    let s = scale.max(1);
    RgbImage::from_fn(size as u32 * s, size as u32 * s, |x, y| {
        let p = (y / s) as usize * size + (x / s) as usize;
        if hand[p] {
            let t = ((half_depth_mm - depth[p]) / (2.0 * half_depth_mm)).clamp(0.0, 1.0);
            let g = (40.0 + 215.0 * t) as u8;
            Rgb([g, g, g])
        } else {
            Rgb([12, 16, 38])
        }
    })
}

/// Draws a skeleton whose points are in crop pixels onto a picture `scale` times the crop.
pub fn draw_skeleton(img: &mut RgbImage, sk: &Skeleton2d<'_>, scale: f64, style: Style) {
    let at = |j: usize| ((sk.points[j][0] + 0.5) * scale, (sk.points[j][1] + 0.5) * scale);
    let r = (scale * 1.6).max(3.0) as i32;
    for &(a, b) in sk.bones {
        let ((x0, y0), (x1, y1)) = (at(a), at(b));
        let c = finger_colour(sk.fingers[b].or(sk.fingers[a]));
        let offsets: &[(f32, f32)] = match style {
            Style::Solid => &[(0.0, 0.0), (1.0, 0.0), (0.0, 1.0)],
            Style::Hollow => &[(0.0, 0.0)],
        };
        for (dx, dy) in offsets {
            draw_line_segment_mut(img, (x0 as f32 + dx, y0 as f32 + dy), (x1 as f32 + dx, y1 as f32 + dy), c);
        }
    }
    for j in 0..sk.points.len() {
        let (x, y) = at(j);
        let c = finger_colour(sk.fingers[j]);
        match style {
            Style::Solid => {
                draw_filled_circle_mut(img, (x as i32, y as i32), r, Rgb([0, 0, 0]));
                draw_filled_circle_mut(img, (x as i32, y as i32), r - 1, c);
            }
            Style::Hollow => draw_hollow_circle_mut(img, (x as i32, y as i32), r, c),
        }
    }
}

/// A crop `scale` times larger with the skeleton of `joints` (camera mm, in `layout`) drawn on
/// it, and `text` as its caption.
pub fn crop_with_skeleton(
    crop: &Crop,
    joints: &[[f64; 3]],
    layout: JointLayout,
    scale: u32,
    text: &str,
) -> RgbImage {
    let t = crop.transform();
    let spec = t.spec();
    let points: Vec<[f64; 2]> = joints
        .iter()
        .map(|&p| {
            let c = t.forward(p);
            [c[0], c[1]]
        })
        .collect();
    let layout = layout.hand();
    let fingers: Vec<Option<Finger>> = (0..layout.len()).map(|j| layout.finger_of(j)).collect();
    let bones = layout.bones();
    let mut img = crop_picture(crop.depth(), crop.hand_mask(), spec.size, (spec.cube_mm / 2.0) as f32, scale);
    let sk = Skeleton2d { points: &points, bones: &bones, fingers: &fingers };
    draw_skeleton(&mut img, &sk, scale as f64, Style::Solid);
    caption(&mut img, text);
    img
}

/// The bundled font, for captions.
fn font() -> FontRef<'static> {
    FontRef::try_from_slice(crate::plot::FONT).expect("the bundled font is valid")
}

/// Writes `text` at the top-left of `img` in white on a dark band.
pub fn caption(img: &mut RgbImage, text: &str) {
    let h = 18.min(img.height());
    for y in 0..h {
        for x in 0..img.width() {
            img.put_pixel(x, y, Rgb([0, 0, 0]));
        }
    }
    draw_text_mut(img, Rgb([255, 255, 255]), 4, 2, PxScale::from(14.0), &font(), text);
}

/// Tiles equally sized pictures into a grid of `columns`, row-major, with a 2-pixel gap.
pub fn contact_sheet(tiles: &[RgbImage], columns: usize) -> RgbImage {
    let Some(first) = tiles.first() else { return RgbImage::new(1, 1) };
    let (w, h) = first.dimensions();
    let cols = columns.clamp(1, tiles.len()) as u32;
    let rows = (tiles.len() as u32).div_ceil(cols);
    let gap = 2;
    let mut sheet =
        RgbImage::from_pixel(cols * (w + gap) - gap, rows * (h + gap) - gap, Rgb([255, 255, 255]));
    for (i, t) in tiles.iter().enumerate() {
        let (cx, cy) = ((i as u32 % cols) * (w + gap), (i as u32 / cols) * (h + gap));
        image::imageops::replace(&mut sheet, t, cx as i64, cy as i64);
    }
    sheet
}

/// PNG bytes of a picture.
pub fn png_bytes(img: &RgbImage) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).expect("encoding to memory");
    out.into_inner()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_joints_in_their_colours() {
        let depth = vec![0.0f32; 16 * 16];
        let hand: Vec<bool> = (0..256).map(|p| p % 16 > 4).collect();
        let mut img = crop_picture(&depth, &hand, 16, 100.0, 4);
        assert_eq!(img.dimensions(), (64, 64));
        assert_eq!(img.get_pixel(0, 0), &Rgb([12, 16, 38]));
        let points = [[4.0, 4.0], [12.0, 12.0]];
        let fingers = [Some(Finger::Thumb), Some(Finger::Ring)];
        draw_skeleton(
            &mut img,
            &Skeleton2d { points: &points, bones: &[(0, 1)], fingers: &fingers },
            4.0,
            Style::Solid,
        );
        assert_eq!(img.get_pixel(18, 18), &finger_colour(Some(Finger::Thumb)));
        assert_eq!(img.get_pixel(50, 50), &finger_colour(Some(Finger::Ring)));
        let sheet = contact_sheet(&[img.clone(), img.clone(), img], 2);
        assert_eq!(sheet.dimensions(), (130, 130));
    }
}
