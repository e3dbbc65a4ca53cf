//! Depth PNGs, fast: NYU's 8-bit RGB (depth mm = (G << 8) | B, R unused) and ICVL's 16-bit grey
//! (mm). Decoding is our own (chunk walk, one-shot libdeflate inflate, unfiltering specialised
//! to the pixel size) because a general decoder alone takes most of the 2 ms budget of
//! reading and cropping a 640x480 frame. Writing goes through the `png` crate, atomically.

use std::path::Path;

use handtree_core::rounding::round_small;
use handtree_core::{DepthImage, write_atomic};

use crate::error::DataError;

/// How depth is stored in a PNG.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DepthPng {
    /// NYU: 8-bit RGB, depth mm = (G << 8) | B.
    NyuRgb8,
    /// ICVL: 16-bit grey, mm.
    Gray16,
}

impl DepthPng {
    fn colour_type(self) -> u8 {
        match self {
            DepthPng::NyuRgb8 => 2,
            DepthPng::Gray16 => 0,
        }
    }

    fn bit_depth(self) -> u8 {
        match self {
            DepthPng::NyuRgb8 => 8,
            DepthPng::Gray16 => 16,
        }
    }

    /// Bytes per pixel.
    fn bpp(self) -> usize {
        match self {
            DepthPng::NyuRgb8 => 3,
            DepthPng::Gray16 => 2,
        }
    }

    /// What a PNG holds, from its header: NYU's 8-bit RGB or 16-bit grey; any other type is
    /// refused with what it is. The readers of a camera's files (`read_camera_depth`) use it.
    pub fn of_png(bytes: &[u8], path: &Path) -> Result<DepthPng, DataError> {
        if bytes.len() < 33 || &bytes[..8] != b"\x89PNG\r\n\x1a\n" || &bytes[12..16] != b"IHDR" {
            return Err(DataError::format(path, "not a PNG file"));
        }
        match (bytes[25], bytes[24]) {
            (2, 8) => Ok(DepthPng::NyuRgb8),
            (0, 16) => Ok(DepthPng::Gray16),
            (colour, depth) => Err(DataError::format(
                path,
                format!(
                    "a {} PNG is not a depth frame (depth PNGs are 16-bit grey, or 8-bit RGB in NYU's encoding)",
                    describe_type(colour, depth)
                ),
            )),
        }
    }

    fn describe(self) -> &'static str {
        match self {
            DepthPng::NyuRgb8 => "8-bit RGB (NYU depth)",
            DepthPng::Gray16 => "16-bit grey (depth in mm)",
        }
    }
}

fn describe_type(colour: u8, depth: u8) -> String {
    let kind = match colour {
        0 => "grey",
        2 => "RGB",
        3 => "palette",
        4 => "grey + alpha",
        6 => "RGBA",
        _ => "unknown colour type",
    };
    format!("{depth}-bit {kind}")
}

/// Reusable buffers of the decoder (compressed and raw bytes), so that decoding a stream of
/// frames allocates nothing after the first.
#[derive(Default)]
pub struct PngScratch {
    idat: Vec<u8>,
    raw: Vec<u8>,
    inflater: Option<libdeflater::Decompressor>,
}

/// The largest side accepted (guards allocations against corrupt headers).
const MAX_SIDE: usize = 16384;

/// Reads a depth PNG of the given kind from `path`.
pub fn read_depth_png(path: &Path, kind: DepthPng) -> Result<DepthImage, DataError> {
    let bytes = crate::error::read_file(path)?;
    let mut out = DepthImage::zeros(0, 0);
    decode_depth_png(&bytes, kind, path, &mut out, &mut PngScratch::default())?;
    Ok(out)
}

/// Reads a depth PNG of the given kind from `path` into `out`, reusing `out`'s and `scratch`'s
/// buffers: what the training readers call per frame.
pub fn read_depth_png_into(
    path: &Path,
    kind: DepthPng,
    out: &mut DepthImage,
    scratch: &mut PngScratch,
) -> Result<(), DataError> {
    let bytes = crate::error::read_file(path)?;
    decode_depth_png(&bytes, kind, path, out, scratch)
}

/// Decodes a depth PNG into `out` (resized as needed). `path` only names the file in errors.
pub fn decode_depth_png(
    bytes: &[u8],
    kind: DepthPng,
    path: &Path,
    out: &mut DepthImage,
    scratch: &mut PngScratch,
) -> Result<(), DataError> {
    let err = |m: String| DataError::format(path, m);
    if bytes.len() < 8 || &bytes[..8] != b"\x89PNG\r\n\x1a\n" {
        return Err(err("not a PNG file".into()));
    }
    let mut p = 8;
    let (mut width, mut height) = (0usize, 0usize);
    let mut ended = false;
    scratch.idat.clear();
    while p < bytes.len() {
        if p + 12 > bytes.len() {
            return Err(err(format!("truncated chunk header at byte {p}")));
        }
        let len = u32::from_be_bytes([bytes[p], bytes[p + 1], bytes[p + 2], bytes[p + 3]]) as usize;
        let ty = &bytes[p + 4..p + 8];
        let data_end = p + 8 + len;
        if data_end + 4 > bytes.len() {
            return Err(err(format!("truncated {} chunk at byte {p}", String::from_utf8_lossy(ty))));
        }
        let data = &bytes[p + 8..data_end];
        match ty {
            b"IHDR" => {
                if len != 13 {
                    return Err(err("malformed IHDR".into()));
                }
                width = u32::from_be_bytes([data[0], data[1], data[2], data[3]]) as usize;
                height = u32::from_be_bytes([data[4], data[5], data[6], data[7]]) as usize;
                let (depth, colour, interlace) = (data[8], data[9], data[12]);
                if (colour, depth) != (kind.colour_type(), kind.bit_depth()) {
                    return Err(err(format!(
                        "expected a {} PNG, found {}",
                        kind.describe(),
                        describe_type(colour, depth)
                    )));
                }
                if data[10] != 0 || data[11] != 0 {
                    return Err(err("unknown PNG compression or filter method".into()));
                }
                if interlace != 0 {
                    return Err(err("interlaced PNGs are not supported as depth frames".into()));
                }
                if width == 0 || height == 0 || width > MAX_SIDE || height > MAX_SIDE {
                    return Err(err(format!("unsupported image size {width}x{height}")));
                }
            }
            b"IDAT" => {
                if width == 0 {
                    return Err(err("IDAT before IHDR".into()));
                }
                scratch.idat.extend_from_slice(data);
            }
            b"IEND" => {
                ended = true;
                break;
            }
            _ => {}
        }
        p = data_end + 4;
    }
    if width == 0 {
        return Err(err("no IHDR chunk".into()));
    }
    if !ended {
        return Err(err("truncated: no IEND chunk".into()));
    }
    let bpp = kind.bpp();
    let stride = 1 + width * bpp;
    scratch.raw.resize(stride * height, 0);
    let inflater = scratch.inflater.get_or_insert_with(libdeflater::Decompressor::new);
    let n = inflater
        .zlib_decompress(&scratch.idat, &mut scratch.raw)
        .map_err(|e| err(format!("corrupt image data ({e:?})")))?;
    if n != scratch.raw.len() {
        return Err(err(format!("image data holds {n} bytes, {width}x{height} needs {}", scratch.raw.len())));
    }
    out.reset(width, height);
    // Unfilter row by row in place; `prev` is the previous unfiltered row (None for row 0).
    let raw = &mut scratch.raw;
    for v in 0..height {
        let start = v * stride;
        let filter = raw[start];
        if filter > 4 {
            return Err(err(format!("row {v}: unknown PNG filter {filter}")));
        }
        let (before, rest) = raw.split_at_mut(start + 1);
        let cur = &mut rest[..width * bpp];
        let prev = (v > 0).then(|| &before[start - stride + 1..start]);
        let row = &mut out.pixels_mut()[v * width..(v + 1) * width];
        match kind {
            DepthPng::NyuRgb8 => {
                unfilter_row::<3>(filter, cur, prev);
                for (d, px) in row.iter_mut().zip(cur.chunks_exact(3)) {
                    *d = u16::from_be_bytes([px[1], px[2]]) as f32;
                }
            }
            DepthPng::Gray16 => {
                unfilter_row::<2>(filter, cur, prev);
                for (d, px) in row.iter_mut().zip(cur.chunks_exact(2)) {
                    *d = u16::from_be_bytes([px[0], px[1]]) as f32;
                }
            }
        }
    }
    Ok(())
}

/// The Paeth predictor of the PNG specification, in stb_image's equivalent form: the predictor
/// is `c` unless the gradient estimate `3c - a - b` falls outside [min(a, b), max(a, b)], which
/// compiles to selects without branches and keeps the dependency on `a` short.
#[inline(always)]
fn paeth(a: u8, b: u8, c: u8) -> u8 {
    let thresh = 3 * c as i16 - (a as i16 + b as i16);
    let (lo, hi) = (a.min(b), a.max(b));
    let t0 = if hi as i16 <= thresh { lo } else { c };
    if thresh <= lo as i16 { hi } else { t0 }
}

/// Undoes one PNG filter on a row of `BPP`-byte pixels; the pixel's bytes form independent
/// dependency chains, which the per-pixel loop lets the CPU run side by side.
#[inline]
fn unfilter_row<const BPP: usize>(filter: u8, cur: &mut [u8], prev: Option<&[u8]>) {
    let pixels = cur.chunks_exact_mut(BPP);
    match (filter, prev) {
        (1, _) | (4, None) => {
            // Sub (Paeth without a previous row is Sub).
            let mut a = [0u8; BPP];
            for px in pixels {
                for k in 0..BPP {
                    a[k] = px[k].wrapping_add(a[k]);
                    px[k] = a[k];
                }
            }
        }
        (2, Some(prev)) => {
            for (x, p) in cur.iter_mut().zip(prev) {
                *x = x.wrapping_add(*p);
            }
        }
        (3, prev) => {
            let mut a = [0u8; BPP];
            for (i, px) in pixels.enumerate() {
                for k in 0..BPP {
                    let b = prev.map_or(0, |p| p[i * BPP + k]);
                    a[k] = px[k].wrapping_add(((a[k] as u16 + b as u16) / 2) as u8);
                    px[k] = a[k];
                }
            }
        }
        (4, Some(prev)) => {
            let (mut a, mut c) = ([0u8; BPP], [0u8; BPP]);
            for (px, up) in pixels.zip(prev.chunks_exact(BPP)) {
                for k in 0..BPP {
                    let b = up[k];
                    a[k] = px[k].wrapping_add(paeth(a[k], b, c[k]));
                    px[k] = a[k];
                    c[k] = b;
                }
            }
        }
        // None (0), and Up on the first row (adds zeros).
        _ => {}
    }
}

/// Writes `depth` as a depth PNG of the given kind, atomically. Depths are rounded to whole mm
/// and must lie in 0..=65535.
pub fn write_depth_png(path: &Path, depth: &DepthImage, kind: DepthPng) -> Result<(), DataError> {
    let bytes = depth_png_bytes(path, depth, kind, 1.0)?;
    write_atomic(path, &bytes).map_err(|e| DataError::io(path, e))
}

/// Writes `depth` (mm) as a 16-bit grey PNG in raw units of `unit_mm` millimetres, as a camera's
/// software exports its frames (a RealSense SR300's 1/8 mm: `unit_mm` 0.125), atomically.
pub fn write_raw_depth_png(path: &Path, depth: &DepthImage, unit_mm: f64) -> Result<(), DataError> {
    let bytes = depth_png_bytes(path, depth, DepthPng::Gray16, unit_mm)?;
    write_atomic(path, &bytes).map_err(|e| DataError::io(path, e))
}

/// The PNG file of `depth` (mm) in raw units of `unit_mm` millimetres, rounded; for writers that
/// store many frames together (`handtree_core::AtomicBatch`). `path` only names the file in the
/// error of a depth that does not fit 0..=65535 raw units.
pub fn depth_png_bytes(
    path: &Path,
    depth: &DepthImage,
    kind: DepthPng,
    unit_mm: f64,
) -> Result<Vec<u8>, DataError> {
    let (w, h) = (depth.width(), depth.height());
    let bpp = kind.bpp();
    let per_mm = 1.0 / unit_mm as f32;
    let storable = |d: f32| (0.0..=65535.0).contains(&(d * per_mm));
    if !depth.pixels().iter().fold(true, |ok, &d| ok & storable(d)) {
        let (i, d) =
            depth.pixels().iter().enumerate().find(|(_, d)| !storable(**d)).expect("a pixel out of range");
        return Err(DataError::format(
            path,
            format!("pixel {i}: depth {d} mm cannot be stored in a PNG in units of {unit_mm} mm"),
        ));
    }
    // The raw value big-endian in the last two bytes: grey16's sample, or NYU's G and B after a
    // zero R. One loop per pixel size, so that the rounding runs several pixels at a time.
    let raw = |d: f32| (round_small(d * per_mm) as u16).to_be_bytes();
    let mut data = vec![0u8; w * h * bpp];
    match kind {
        DepthPng::Gray16 => {
            for (&d, out) in depth.pixels().iter().zip(data.chunks_exact_mut(2)) {
                out.copy_from_slice(&raw(d));
            }
        }
        DepthPng::NyuRgb8 => {
            for (&d, out) in depth.pixels().iter().zip(data.chunks_exact_mut(3)) {
                out[1..].copy_from_slice(&raw(d));
            }
        }
    }
    let mut bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut bytes, w as u32, h as u32);
        enc.set_color(match kind {
            DepthPng::NyuRgb8 => png::ColorType::Rgb,
            DepthPng::Gray16 => png::ColorType::Grayscale,
        });
        enc.set_depth(match kind {
            DepthPng::NyuRgb8 => png::BitDepth::Eight,
            DepthPng::Gray16 => png::BitDepth::Sixteen,
        });
        enc.set_compression(png::Compression::Fast);
        enc.set_filter(png::Filter::Sub);
        let mut writer = enc.write_header().map_err(|e| DataError::format(path, e.to_string()))?;
        writer.write_image_data(&data).map_err(|e| DataError::format(path, e.to_string()))?;
    }
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> DepthImage {
        let (w, h) = (37, 23);
        let mm = (0..w * h).map(|i| if i % 7 == 0 { 0.0 } else { (300 + (i * 37) % 2000) as f32 }).collect();
        DepthImage::from_mm(w, h, mm)
    }

    /// A camera's 16-bit frames in 1/8 mm read back to within half a unit by what they are, and
    /// an NYU frame beside them by what it is; a palette PNG is refused by its type.
    #[test]
    fn camera_files_are_read_by_what_they_hold() {
        let dir = tempfile::tempdir().unwrap();
        let mut depth = sample();
        depth
            .pixels_mut()
            .iter_mut()
            .enumerate()
            .for_each(|(i, d)| *d += if *d > 0.0 { 0.37 * (i % 3) as f32 } else { 0.0 });
        let sensor = crate::Sensor {
            fx: 1.0,
            fy: 1.0,
            cx: 0.0,
            cy: 0.0,
            width: 37,
            height: 23,
            depth_scale_mm: 0.125,
        };
        let raw = dir.path().join("raw.png");
        write_raw_depth_png(&raw, &depth, 0.125).unwrap();
        let back = crate::frames::read_camera_depth(&raw, &sensor, "cam").unwrap();
        for (a, b) in depth.pixels().iter().zip(back.pixels()) {
            assert!((a - b).abs() <= 0.0625 + 1e-4, "{a} vs {b}");
        }
        let nyu = dir.path().join("nyu.png");
        write_depth_png(&nyu, &depth, DepthPng::NyuRgb8).unwrap();
        let back = crate::frames::read_camera_depth(&nyu, &sensor, "cam").unwrap();
        assert!(
            depth.pixels().iter().zip(back.pixels()).all(|(a, b)| (a.round() - b).abs() < 1e-6),
            "mm, unscaled"
        );
        let mut bytes = std::fs::read(&nyu).unwrap();
        bytes[25] = 3;
        let err = DepthPng::of_png(&bytes, &nyu).unwrap_err().to_string();
        assert!(err.contains("8-bit palette PNG is not a depth frame"), "{err}");
    }

    /// A depth that 16 bits cannot hold in the unit asked for (too far, negative, NaN) is an
    /// error naming the file and the first such pixel, and nothing is written.
    #[test]
    fn depths_out_of_range_are_refused_by_pixel() {
        let dir = tempfile::tempdir().unwrap();
        for (bad, unit) in [(70_000.0f32, 1.0), (9_000.0, 0.125), (-3.0, 1.0), (f32::NAN, 1.0)] {
            let mut depth = sample();
            depth.pixels_mut()[40] = bad;
            depth.pixels_mut()[90] = bad;
            let p = dir.path().join("far.png");
            let err = write_raw_depth_png(&p, &depth, unit).unwrap_err().to_string();
            assert!(err.contains("far.png") && err.contains("pixel 40:"), "{err}");
            assert!(!p.exists(), "{bad}: nothing written");
        }
    }

    #[test]
    fn round_trips_both_kinds() {
        let dir = tempfile::tempdir().unwrap();
        for kind in [DepthPng::NyuRgb8, DepthPng::Gray16] {
            let p = dir.path().join("d.png");
            write_depth_png(&p, &sample(), kind).unwrap();
            assert_eq!(read_depth_png(&p, kind).unwrap(), sample());
        }
    }

    /// Our decoder agrees with the `png` crate on every filter type (the encoder's adaptive
    /// filter picks all five on this image).
    #[test]
    fn agrees_with_the_png_crate_on_all_filters() {
        let (w, h) = (64usize, 40usize);
        let mut rgb = Vec::new();
        for v in 0..h {
            for u in 0..w {
                rgb.extend_from_slice(&[(u * v) as u8, (u * 3 + v) as u8, ((v * 7) ^ u) as u8]);
            }
        }
        for filter in
            [png::Filter::NoFilter, png::Filter::Sub, png::Filter::Up, png::Filter::Avg, png::Filter::Paeth]
        {
            let mut bytes = Vec::new();
            let mut enc = png::Encoder::new(&mut bytes, w as u32, h as u32);
            enc.set_color(png::ColorType::Rgb);
            enc.set_filter(filter);
            enc.write_header().unwrap().write_image_data(&rgb).unwrap();
            let mut out = DepthImage::zeros(0, 0);
            decode_depth_png(
                &bytes,
                DepthPng::NyuRgb8,
                Path::new("x.png"),
                &mut out,
                &mut PngScratch::default(),
            )
            .unwrap();
            for (i, &d) in out.pixels().iter().enumerate() {
                let want = ((rgb[3 * i + 1] as u32) << 8 | rgb[3 * i + 2] as u32) as f32;
                assert_eq!(d, want, "{filter:?} pixel {i}");
            }
        }
    }

    #[test]
    fn wrong_type_and_truncation_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("grey.png");
        write_depth_png(&p, &sample(), DepthPng::Gray16).unwrap();
        let e = read_depth_png(&p, DepthPng::NyuRgb8).unwrap_err().to_string();
        assert!(
            e.contains("grey.png") && e.contains("expected a 8-bit RGB (NYU depth) PNG, found 16-bit grey"),
            "{e}"
        );
        let bytes = std::fs::read(&p).unwrap();
        let cut = dir.path().join("cut.png");
        std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
        let e = read_depth_png(&cut, DepthPng::Gray16).unwrap_err().to_string();
        assert!(e.contains("cut.png") && e.contains("truncated"), "{e}");
        let e = read_depth_png(&dir.path().join("none.png"), DepthPng::Gray16).unwrap_err().to_string();
        assert!(e.contains("none.png"), "{e}");
    }

    #[test]
    fn reads_the_real_nyu_frame() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/nyu/samples/depth_1_0000001.png");
        let d = read_depth_png(&p, DepthPng::NyuRgb8).unwrap();
        assert_eq!((d.width(), d.height()), (640, 480));
        // The labelled palm point (line 1 of the ground truth: u 210.2, v 268.6, d 778.3 mm) lies
        // on the hand surface: the reading there is within a few cm in front of it.
        let s = d.at(210, 269);
        assert!(s > 700.0 && s < 800.0, "{s}");
    }
}
