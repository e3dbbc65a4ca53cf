//! The field's figures as PNG bytes: success-rate curves of several methods on one chart, and
//! per-joint mean errors as bars grouped by joint. Text uses a bundled DejaVu Sans (no system
//! fonts needed); drawing happens in memory so that callers can write files atomically.

use std::io::Cursor;
use std::sync::OnceLock;

use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::FontStyle;

/// The bundled font (DejaVu Sans, Bitstream Vera licence: `assets/DejaVuSans-LICENSE.txt`).
pub(crate) const FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
const FAMILY: &str = "sans-serif";

/// A drawing or encoding failure.
#[derive(Debug, thiserror::Error)]
#[error("cannot draw {what}: {message}")]
pub struct PlotError {
    what: &'static str,
    message: String,
}

/// One named series: a curve (one value per threshold) or one method's bars (one per joint).
#[derive(Debug, Clone, Copy)]
pub struct Series<'a> {
    /// Legend text.
    pub label: &'a str,
    /// Values: fractions in 0..=1 for curves, mm for bars.
    pub values: &'a [f64],
}

/// Registers the bundled font with plotters once per process.
fn ensure_font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok =
        *REGISTERED.get_or_init(|| plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    ok.then_some(()).ok_or(PlotError { what: "text", message: "bundled font is invalid".into() })
}

/// Distinct colours (Tableau 20, dark tones first), cycled for more series.
fn colour(i: usize) -> RGBColor {
    const P: [(u8, u8, u8); 20] = [
        (31, 119, 180),
        (255, 127, 14),
        (44, 160, 44),
        (214, 39, 40),
        (148, 103, 189),
        (140, 86, 75),
        (227, 119, 194),
        (127, 127, 127),
        (188, 189, 34),
        (23, 190, 207),
        (174, 199, 232),
        (255, 187, 120),
        (152, 223, 138),
        (255, 152, 150),
        (197, 176, 213),
        (196, 156, 148),
        (247, 182, 210),
        (199, 199, 199),
        (219, 219, 141),
        (158, 218, 229),
    ];
    let (r, g, b) = P[i % P.len()];
    RGBColor(r, g, b)
}

fn draw_err<E: std::fmt::Debug>(what: &'static str) -> impl Fn(E) -> PlotError {
    move |e| PlotError { what, message: format!("{e:?}") }
}

/// A chart with f64 axes on the bitmap backend.
type F64Chart<'a, 'b> = ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// The legend of the series drawn so far, in the style of every chart here.
fn draw_legend<'a, 'b: 'a>(
    chart: &mut F64Chart<'a, 'b>,
    position: SeriesLabelPosition,
    what: &'static str,
) -> Result<(), PlotError> {
    chart
        .configure_series_labels()
        .position(position)
        .label_font((FAMILY, 15))
        .background_style(WHITE.mix(0.9))
        .border_style(RGBColor(160, 160, 160))
        .draw()
        .map_err(draw_err(what))
}

/// Encodes an RGB8 buffer as PNG.
fn encode_png(buf: Vec<u8>, (w, h): (u32, u32), what: &'static str) -> Result<Vec<u8>, PlotError> {
    let img =
        image::RgbImage::from_raw(w, h, buf).ok_or(PlotError { what, message: "buffer size".into() })?;
    let mut out = Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).map_err(draw_err(what))?;
    Ok(out.into_inner())
}

/// A success-rate chart: one curve per series (values are fractions at `thresholds_mm`),
/// y in percent, legend at the lower right as in the field's figures.
pub fn success_chart(
    title: &str,
    x_desc: &str,
    thresholds_mm: &[f64],
    curves: &[Series<'_>],
) -> Result<Vec<u8>, PlotError> {
    const WHAT: &str = "success-rate chart";
    ensure_font()?;
    let size = (1000u32, 720u32);
    let mut buf = vec![255u8; (size.0 * size.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err(WHAT))?;
        let x_max = thresholds_mm.last().copied().unwrap_or(80.0);
        let mut chart = ChartBuilder::on(&root)
            .caption(title, (FAMILY, 26))
            .margin(16)
            .x_label_area_size(50)
            .y_label_area_size(64)
            .build_cartesian_2d(0.0..x_max, 0.0..100.0)
            .map_err(draw_err(WHAT))?;
        chart
            .configure_mesh()
            .x_desc(x_desc)
            .y_desc("Fraction of frames within distance (%)")
            .label_style((FAMILY, 16))
            .axis_desc_style((FAMILY, 18))
            .x_labels(9)
            .y_labels(11)
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_label_formatter(&|y| format!("{y:.0}"))
            .light_line_style(RGBColor(235, 235, 235))
            .bold_line_style(RGBColor(205, 205, 205))
            .draw()
            .map_err(draw_err(WHAT))?;
        for (i, s) in curves.iter().enumerate() {
            let c = colour(i);
            let points = thresholds_mm.iter().zip(s.values).map(|(&t, &v)| (t, 100.0 * v));
            chart
                .draw_series(LineSeries::new(points, c.stroke_width(2)))
                .map_err(draw_err(WHAT))?
                .label(s.label)
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 24, y)], c.stroke_width(3)));
        }
        draw_legend(&mut chart, SeriesLabelPosition::LowerRight, WHAT)?;
        root.present().map_err(draw_err(WHAT))?;
    }
    encode_png(buf, size, WHAT)
}

/// A line chart of (x, y) series, e.g. a training curve: held-out error over time.
pub fn line_chart(
    title: &str,
    x_desc: &str,
    y_desc: &str,
    series: &[(&str, &[(f64, f64)])],
) -> Result<Vec<u8>, PlotError> {
    const WHAT: &str = "line chart";
    ensure_font()?;
    let size = (1000u32, 640u32);
    let mut buf = vec![255u8; (size.0 * size.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err(WHAT))?;
        let points = series.iter().flat_map(|(_, p)| p.iter());
        let (x_max, y_max) = points.fold((0.0f64, 0.0f64), |(a, b), &(x, y)| (a.max(x), b.max(y)));
        let mut chart = ChartBuilder::on(&root)
            .caption(title, (FAMILY, 24))
            .margin(16)
            .x_label_area_size(50)
            .y_label_area_size(64)
            .build_cartesian_2d(0.0..x_max.max(1e-9) * 1.02, 0.0..y_max.max(1e-9) * 1.08)
            .map_err(draw_err(WHAT))?;
        chart
            .configure_mesh()
            .x_desc(x_desc)
            .y_desc(y_desc)
            .label_style((FAMILY, 15))
            .axis_desc_style((FAMILY, 17))
            .light_line_style(RGBColor(235, 235, 235))
            .bold_line_style(RGBColor(205, 205, 205))
            .draw()
            .map_err(draw_err(WHAT))?;
        for (i, (label, pts)) in series.iter().enumerate() {
            let c = colour(i);
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))
                .map_err(draw_err(WHAT))?
                .label(*label)
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 24, y)], c.stroke_width(3)));
            chart.draw_series(pts.iter().map(|&p| Circle::new(p, 3, c.filled()))).map_err(draw_err(WHAT))?;
        }
        draw_legend(&mut chart, SeriesLabelPosition::UpperRight, WHAT)?;
        root.present().map_err(draw_err(WHAT))?;
    }
    encode_png(buf, size, WHAT)
}

/// Per-joint mean errors (mm) as bars grouped by joint, one colour per method; `joint_labels`
/// name the groups (the field's short labels, with a trailing "Mean" group if the caller adds it).
pub fn per_joint_chart(
    title: &str,
    joint_labels: &[String],
    methods: &[Series<'_>],
) -> Result<Vec<u8>, PlotError> {
    const WHAT: &str = "per-joint chart";
    const LEGEND_FONT: u32 = 15;
    ensure_font()?;
    let groups = joint_labels.len();
    let bars_width = (groups as u32 * 22 * methods.len().max(1) as u32 / 2).clamp(760, 2160);
    // The legend is as wide as its longest label (swatch, gap, text, margin).
    let mut legend_width = 240u32;
    {
        let mut probe = [255u8; 3];
        let area = BitMapBackend::with_buffer(&mut probe, (1, 1)).into_drawing_area();
        for m in methods {
            let (w, _) = area
                .estimate_text_size(m.label, &TextStyle::from((FAMILY, LEGEND_FONT).into_font()))
                .map_err(draw_err(WHAT))?;
            legend_width = legend_width.max(32 + w + 16);
        }
    }
    let size = (bars_width + legend_width, 720u32);
    let mut buf = vec![255u8; (size.0 * size.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err(WHAT))?;
        let (plot_area, legend_area) = root.split_horizontally(bars_width);
        let y_max = methods.iter().flat_map(|m| m.values.iter().copied()).fold(0.0f64, f64::max);
        let y_max = (y_max * 1.15).max(1.0).ceil();
        // x in thousandths of a group (integer axes take explicit key points and formatters):
        // group g spans [1000 g, 1000 (g + 1)), its label sits at the centre.
        const UNIT: i32 = 1000;
        let centres: Vec<i32> = (0..groups as i32).map(|g| g * UNIT + UNIT / 2).collect();
        let label_of = |x: &i32| {
            let g = (x / UNIT) as usize;
            if x % UNIT == UNIT / 2 {
                joint_labels.get(g).cloned().unwrap_or_default()
            } else {
                String::new()
            }
        };
        let mut chart = ChartBuilder::on(&plot_area)
            .caption(title, (FAMILY, 26))
            .margin(16)
            .x_label_area_size(44)
            .y_label_area_size(64)
            .build_cartesian_2d((0..groups as i32 * UNIT).with_key_points(centres), 0.0..y_max)
            .map_err(draw_err(WHAT))?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_label_formatter(&label_of)
            .y_desc("Mean error (mm)")
            .y_label_formatter(&|y| format!("{y:.0}"))
            .label_style((FAMILY, 16))
            .axis_desc_style((FAMILY, 18))
            .light_line_style(RGBColor(235, 235, 235))
            .bold_line_style(RGBColor(205, 205, 205))
            .draw()
            .map_err(draw_err(WHAT))?;
        let width = (UNIT as f64 * 0.84 / methods.len().max(1) as f64) as i32;
        for (i, m) in methods.iter().enumerate() {
            let c = colour(i);
            let bars = m.values.iter().enumerate().map(|(g, &v)| {
                let x0 = g as i32 * UNIT + UNIT * 8 / 100 + i as i32 * width;
                Rectangle::new([(x0, 0.0), (x0 + width * 92 / 100, v)], c.filled())
            });
            chart.draw_series(bars).map_err(draw_err(WHAT))?;
        }
        // The legend beside the chart, so that it never hides a bar.
        for (i, m) in methods.iter().enumerate() {
            let y = 60 + 24 * i as i32;
            legend_area
                .draw(&Rectangle::new([(8, y - 7), (24, y + 7)], colour(i).filled()))
                .map_err(draw_err(WHAT))?;
            legend_area
                .draw(&Text::new(m.label.to_string(), (32, y - 9), (FAMILY, LEGEND_FONT)))
                .map_err(draw_err(WHAT))?;
        }
        root.present().map_err(draw_err(WHAT))?;
    }
    encode_png(buf, size, WHAT)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decode(png: &[u8]) -> image::RgbImage {
        image::load_from_memory(png).unwrap().to_rgb8()
    }

    #[test]
    fn charts_render_with_the_bundled_font() {
        let t: Vec<f64> = (0..=80).map(f64::from).collect();
        let a: Vec<f64> = t.iter().map(|x| (x / 40.0).min(1.0)).collect();
        let b: Vec<f64> = t.iter().map(|x| (x / 80.0).min(1.0)).collect();
        let png = success_chart(
            "t",
            "x",
            &t,
            &[Series { label: "A", values: &a }, Series { label: "B", values: &b }],
        )
        .unwrap();
        let img = decode(&png);
        assert_eq!(img.dimensions(), (1000, 720));
        // Both curve colours appear.
        for c in [colour(0), colour(1)] {
            assert!(img.pixels().any(|p| p.0 == [c.0, c.1, c.2]), "colour {c:?} missing");
        }
        let labels = vec!["P1".to_string(), "Mean".to_string()];
        let png = per_joint_chart("t", &labels, &[Series { label: "A", values: &[3.0, 5.0] }]).unwrap();
        let img = decode(&png);
        assert!(img.pixels().any(|p| p.0 == [colour(0).0, colour(0).1, colour(0).2]));
        // Text was drawn: dark anti-aliased glyph pixels exist outside the bars.
        assert!(img.pixels().filter(|p| p.0[0] < 60 && p.0[1] < 60 && p.0[2] < 60).count() > 200);
        // A long legend label widens the picture and ends inside it: the last pixel columns are
        // blank.
        let long = "4:3+viewpoint+fusion, trained with a long descriptive name (14.88 mm)";
        let png = per_joint_chart("t", &labels, &[Series { label: long, values: &[3.0, 5.0] }]).unwrap();
        let wide = decode(&png);
        assert!(wide.width() > img.width());
        let (w, h) = wide.dimensions();
        for x in w - 12..w {
            assert!((0..h).all(|y| wide.get_pixel(x, y).0 == [255, 255, 255]), "text at column {x}");
        }
    }
}
