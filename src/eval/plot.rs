//! The devkit's figures as PNG: the x-z path of ground truth and estimates, and the
//! translation and rotation errors against path length and against speed.
//!
//! Drawing goes into an in-memory RGB buffer (plotters' bitmap backend without its image
//! encoder) and is encoded with the `image` crate, which the crate already uses; text uses
//! the bundled DejaVu Sans, so nothing depends on the fonts installed on the machine.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};

use super::metric::SegmentSummary;
use super::SequenceReport;
use crate::error::{Error, Result};
use crate::io::flo::FlowField;
use crate::io::flow_color::{colour_wheel, flow_colour, flow_to_rgb};
use crate::io::kitti::Pose;
use crate::io::write_atomically;

/// Size (width, height) in pixels of the x-z path plot.
pub const PATH_PLOT_SIZE: (u32, u32) = (900, 900);
/// Size (width, height) in pixels of each error plot.
pub const ERROR_PLOT_SIZE: (u32, u32) = (900, 600);

type DrawResult = std::result::Result<(), Box<dyn std::error::Error>>;
type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

const FONT: &str = "sans-serif";
const GT_COLOUR: RGBColor = RGBColor(0, 0, 0);
/// Estimate colours, in order; chosen to stay distinct from each other and from black.
const COLOURS: [RGBColor; 6] = [
    RGBColor(220, 30, 30),
    RGBColor(30, 80, 220),
    RGBColor(0, 150, 60),
    RGBColor(200, 0, 200),
    RGBColor(240, 140, 0),
    RGBColor(0, 170, 190),
];

/// Registers the bundled font under plotters' default family once per process; plotters'
/// ab_glyph backend has no other font source.
fn ensure_font() -> Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED
        .get_or_init(|| register_font(FONT, FontStyle::Normal, include_bytes!("../../assets/DejaVuSans.ttf")).is_ok());
    if ok {
        Ok(())
    } else {
        Err(Error::Invalid("the bundled font assets/DejaVuSans.ttf could not be loaded".into()))
    }
}

/// Renders one figure into a PNG file, returning its path.
fn render(path: PathBuf, size: (u32, u32), draw: impl FnOnce(&Area) -> DrawResult) -> Result<PathBuf> {
    let (w, h) = size;
    let mut buffer = vec![0u8; w as usize * h as usize * 3];
    draw_on(&path, &mut buffer, size, draw)?;
    encode_png(path, size, buffer)
}

/// Draws on an RGB buffer that already holds an image.
fn draw_on(path: &Path, buffer: &mut [u8], size: (u32, u32), draw: impl FnOnce(&Area) -> DrawResult) -> Result<()> {
    let root = BitMapBackend::with_buffer(buffer, size).into_drawing_area();
    draw(&root)
        .and_then(|()| root.present().map_err(Into::into))
        .map_err(|e| Error::file(path, format!("drawing the plot failed: {e}")))
}

fn encode_png(path: PathBuf, (w, h): (u32, u32), buffer: Vec<u8>) -> Result<PathBuf> {
    let image =
        image::RgbImage::from_raw(w, h, buffer).ok_or_else(|| Error::file(&path, "plot buffer has the wrong size"))?;
    let mut png = Vec::new();
    image
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| Error::file(&path, format!("PNG encoding failed: {e}")))?;
    write_atomically(&path, &png)?;
    Ok(path)
}

/// Width of the colour key beside a flow image, and the wheel's radius.
const KEY_WIDTH: u32 = 190;
const KEY_RADIUS: i32 = 56;

/// Writes the flow as a Middlebury colour image with its key on the right: the colour wheel
/// (a displacement's colour is the wheel's at that offset from the centre, +u right, +v
/// down), the scale (the wheel's rim is full saturation) and the axes. Returns the scale in
/// px.
pub fn write_flow_image(path: &Path, field: &FlowField) -> Result<f32> {
    ensure_font()?;
    let (rgb, scale) = flow_to_rgb(field, None);
    let (w, h) = (field.width() as u32, field.height() as u32);
    let key_height = 2 * KEY_RADIUS as u32 + 96;
    let size = (w + KEY_WIDTH, h.max(key_height));
    let mut buffer = vec![255u8; size.0 as usize * size.1 as usize * 3];
    let row = |y: u32| (y as usize * size.0 as usize) * 3;
    for y in 0..h {
        let src = &rgb[y as usize * w as usize * 3..][..w as usize * 3];
        buffer[row(y)..][..w as usize * 3].copy_from_slice(src);
    }
    let (cx, cy) = (w as i32 + KEY_WIDTH as i32 / 2, 12 + KEY_RADIUS);
    let wheel = colour_wheel();
    for dy in -KEY_RADIUS..=KEY_RADIUS {
        for dx in -KEY_RADIUS..=KEY_RADIUS {
            if dx * dx + dy * dy <= KEY_RADIUS * KEY_RADIUS {
                let f = scale / KEY_RADIUS as f32;
                let c = flow_colour(dx as f32 * f, dy as f32 * f, scale, &wheel);
                let at = row((cy + dy) as u32) + (cx + dx) as usize * 3;
                buffer[at..at + 3].copy_from_slice(&c);
            }
        }
    }
    draw_on(path, &mut buffer, size, |root| {
        let grey = RGBColor(90, 90, 90);
        root.draw(&PathElement::new(vec![(cx - KEY_RADIUS, cy), (cx + KEY_RADIUS, cy)], grey))?;
        root.draw(&PathElement::new(vec![(cx, cy - KEY_RADIUS), (cx, cy + KEY_RADIUS)], grey))?;
        root.draw(&Circle::new((cx, cy), KEY_RADIUS, grey))?;
        let text = |s: String, y: i32| Text::new(s, (w as i32 + 10, y), (FONT, 14).into_font().color(&BLACK));
        root.draw(&Text::new("+u", (cx + KEY_RADIUS - 16, cy + 3), (FONT, 12).into_font().color(&BLACK)))?;
        root.draw(&Text::new("+v", (cx + 4, cy + KEY_RADIUS - 16), (FONT, 12).into_font().color(&BLACK)))?;
        let y0 = cy + KEY_RADIUS + 10;
        root.draw(&text("colour = direction".into(), y0))?;
        root.draw(&text(format!("rim = {scale:.1} px (full colour)"), y0 + 20))?;
        root.draw(&text("white = no motion".into(), y0 + 40))?;
        root.draw(&text("black = unknown".into(), y0 + 60))?;
        Ok(())
    })?;
    encode_png(path.to_path_buf(), size, buffer)?;
    Ok(scale)
}

/// A file-name-safe version of a sequence name.
fn file_stem(name: &str) -> String {
    let cleaned: String =
        name.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' }).collect();
    if cleaned.is_empty() {
        "sequence".to_string()
    } else {
        cleaned
    }
}

fn legend_line(colour: RGBColor) -> impl Fn((i32, i32)) -> PathElement<(i32, i32)> {
    move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], colour.stroke_width(3))
}

/// Writes the devkit's five figures for one sequence into `dir` (created if needed):
/// `NAME_path.png` with the ground truth and every estimate in `estimates` (label, poses;
/// pass aligned poses to show an alignment), and `NAME_tl/rl/ts/rs.png`, the errors of
/// `report` against path length and speed, labelled as the first estimate. Returns the
/// paths written.
pub fn write_plots(
    dir: &Path,
    gt: &[Pose],
    estimates: &[(&str, &[Pose])],
    report: &SequenceReport,
) -> Result<Vec<PathBuf>> {
    ensure_font()?;
    plot_folder(dir)?;
    let stem = file_stem(&report.name);
    let path = render(dir.join(format!("{stem}_path.png")), PATH_PLOT_SIZE, |root| {
        draw_path(root, &report.name, gt, estimates)
    })?;
    let label = estimates.first().map_or("estimate", |(label, _)| label);
    let mut written = vec![path];
    written.extend(write_error_plots(dir, &report.name, label, &report.kitti)?);
    Ok(written)
}

/// Writes only the x-z trajectory figure to `path` (ground truth may be empty).
pub fn write_path_plot(path: &Path, name: &str, gt: &[Pose], estimates: &[(&str, &[Pose])]) -> Result<PathBuf> {
    ensure_font()?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        plot_folder(dir)?;
    }
    render(path.to_path_buf(), PATH_PLOT_SIZE, |root| draw_path(root, name, gt, estimates))
}

/// Writes the four error figures (`PREFIX_tl.png`, `_rl`, `_ts`, `_rs`) of a segment
/// summary, e.g. the pooled one as the devkit's `avg` plots.
pub fn write_error_plots(dir: &Path, prefix: &str, label: &str, summary: &SegmentSummary) -> Result<Vec<PathBuf>> {
    ensure_font()?;
    plot_folder(dir)?;
    let stem = file_stem(prefix);
    let by_length: Vec<(f64, f64, f64)> =
        summary.by_length.iter().map(|b| (b.length_m, b.t_rel_percent, b.r_rel_deg_per_100m)).collect();
    let by_speed: Vec<(f64, f64, f64)> =
        summary.by_speed.iter().map(|b| (b.speed_km_h, b.t_rel_percent, b.r_rel_deg_per_100m)).collect();
    let specs = [
        ("tl", "translation error vs path length", "Path Length [m]", "Translation Error [%]", &by_length, false),
        ("rl", "rotation error vs path length", "Path Length [m]", "Rotation Error [deg/100 m]", &by_length, true),
        ("ts", "translation error vs speed", "Speed [km/h]", "Translation Error [%]", &by_speed, false),
        ("rs", "rotation error vs speed", "Speed [km/h]", "Rotation Error [deg/100 m]", &by_speed, true),
    ];
    let mut written = Vec::new();
    for (suffix, what, x_desc, y_desc, data, rotation) in specs {
        let points: Vec<(f64, f64)> = data.iter().map(|&(x, t, r)| (x, if rotation { r } else { t })).collect();
        let title = format!("{prefix}: {what}");
        let path = dir.join(format!("{stem}_{suffix}.png"));
        written.push(render(path, ERROR_PLOT_SIZE, |root| draw_error(root, &title, x_desc, y_desc, label, &points))?);
    }
    Ok(written)
}

/// Axis ranges around the points with equal metres per pixel on both axes, given the
/// plotting area's pixel size, so the path keeps its true shape.
fn equal_scale_ranges(points: &[(f64, f64)], pixels: (u32, u32)) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for &(x, y) in points {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if !(x0.is_finite() && x1.is_finite() && y0.is_finite() && y1.is_finite()) {
        (x0, x1, y0, y1) = (-1.0, 1.0, -1.0, 1.0);
    }
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    let (pw, ph) = (pixels.0.max(1) as f64, pixels.1.max(1) as f64);
    // Metres per pixel: the larger need of the two axes, with a 5 % border and at least 1 m.
    let span = ((x1 - x0) / pw).max((y1 - y0) / ph).max(1.0 / pw.min(ph)) * 1.1;
    (cx - 0.5 * span * pw..cx + 0.5 * span * pw, cy - 0.5 * span * ph..cy + 0.5 * span * ph)
}

/// The points with each kept point at least `min_step` from the previous kept one (the
/// first and last are always kept).
fn thin(points: &[(f64, f64)], min_step: f64) -> Vec<(f64, f64)> {
    let mut kept: Vec<(f64, f64)> = Vec::with_capacity(points.len());
    for (i, &p) in points.iter().enumerate() {
        let far = kept.last().is_none_or(|&(x, y)| (p.0 - x).hypot(p.1 - y) >= min_step);
        if far || i + 1 == points.len() {
            kept.push(p);
        }
    }
    kept
}

/// A long path as short overlapping polylines. plotters fills a wide polyline as one
/// polygon, so where a trajectory crosses or retraces itself (loop closures in KITTI) the
/// fill cancels and the line turns into dashes; short pieces cannot overlap themselves.
fn pieces(points: &[(f64, f64)], style: ShapeStyle) -> Vec<PathElement<(f64, f64)>> {
    const PIECE: usize = 6;
    if points.len() < 2 {
        return vec![PathElement::new(points.to_vec(), style)];
    }
    (0..points.len() - 1)
        .step_by(PIECE - 1)
        .map(|start| PathElement::new(points[start..(start + PIECE).min(points.len())].to_vec(), style))
        .collect()
}

fn draw_path(root: &Area, name: &str, gt: &[Pose], estimates: &[(&str, &[Pose])]) -> DrawResult {
    root.fill(&WHITE)?;
    let area = root.titled(&format!("{name}: trajectory (x-z plane)"), (FONT, 26))?;
    let xz = |poses: &[Pose]| -> Vec<(f64, f64)> { poses.iter().map(|p| (p.at(0, 3), p.at(2, 3))).collect() };
    let gt_xz = xz(gt);
    let est_xz: Vec<Vec<(f64, f64)>> = estimates.iter().map(|(_, poses)| xz(poses)).collect();
    let all: Vec<(f64, f64)> = gt_xz.iter().chain(est_xz.iter().flatten()).copied().collect();
    let build = |x: std::ops::Range<f64>, z: std::ops::Range<f64>| {
        ChartBuilder::on(&area).margin(20).x_label_area_size(55).y_label_area_size(80).build_cartesian_2d(x, z)
    };
    // Building a chart draws nothing; the first build only measures the plotting area.
    let pixels = build(0.0..1.0, 0.0..1.0)?.plotting_area().dim_in_pixel();
    let (xr, zr) = equal_scale_ranges(&all, pixels);
    // Wide polylines made of sub-pixel steps render as specks in plotters, so drop points
    // closer than 1.5 px to the previous kept one; the drawn shape is unchanged.
    let min_step = 1.5 * (xr.end - xr.start) / pixels.0.max(1) as f64;
    let gt_xz = thin(&gt_xz, min_step);
    let est_xz: Vec<Vec<(f64, f64)>> = est_xz.iter().map(|p| thin(p, min_step)).collect();
    let mut chart = build(xr, zr)?;
    chart
        .configure_mesh()
        .x_desc("x [m]")
        .y_desc("z [m]")
        .label_style((FONT, 16))
        .axis_desc_style((FONT, 20))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    chart.draw_series(pieces(&gt_xz, GT_COLOUR.stroke_width(3)))?.label("ground truth").legend(legend_line(GT_COLOUR));
    for (k, ((label, _), points)) in estimates.iter().zip(&est_xz).enumerate() {
        let colour = COLOURS[k % COLOURS.len()];
        chart.draw_series(pieces(points, colour.stroke_width(2)))?.label(*label).legend(legend_line(colour));
    }
    if let Some(&start) = gt_xz.first().or_else(|| est_xz.iter().find_map(|p| p.first())) {
        chart
            .draw_series(std::iter::once(Circle::new(start, 8, GT_COLOUR.filled())))?
            .label("start")
            .legend(|(x, y)| Circle::new((x + 12, y), 6, GT_COLOUR.filled()));
    }
    // Each path's end as a hollow square in its colour.
    let ends: Vec<(RGBColor, (f64, f64))> = gt_xz
        .last()
        .map(|&p| (GT_COLOUR, p))
        .into_iter()
        .chain(est_xz.iter().enumerate().filter_map(|(k, p)| p.last().map(|&e| (COLOURS[k % COLOURS.len()], e))))
        .collect();
    if !ends.is_empty() {
        let square = |(x, y): (i32, i32), colour: RGBColor| {
            Rectangle::new([(x - 7, y - 7), (x + 7, y + 7)], colour.stroke_width(3))
        };
        chart
            .draw_series(ends.iter().map(|&(colour, at)| EmptyElement::at(at) + square((0, 0), colour)))?
            .label("end")
            .legend(move |(x, y)| square((x + 12, y), GT_COLOUR));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FONT, 18))
        .draw()?;
    Ok(())
}

fn draw_error(root: &Area, title: &str, x_desc: &str, y_desc: &str, label: &str, points: &[(f64, f64)]) -> DrawResult {
    root.fill(&WHITE)?;
    let x_max = points.iter().map(|p| p.0).fold(0.0, f64::max);
    let y_max = points.iter().map(|p| p.1).filter(|v| v.is_finite()).fold(0.0, f64::max);
    let x_range = 0.0..if x_max > 0.0 { x_max * 1.1 } else { 1.0 };
    let y_range = 0.0..if y_max > 0.0 { y_max * 1.15 } else { 1.0 };
    let mut chart = ChartBuilder::on(root)
        .caption(title, (FONT, 24))
        .margin(20)
        .x_label_area_size(55)
        .y_label_area_size(80)
        .build_cartesian_2d(x_range, y_range)?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style((FONT, 16))
        .axis_desc_style((FONT, 20))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    let colour = COLOURS[0];
    if points.is_empty() {
        // No bin holds three segments (a path under ~100 m): say so rather than leave a
        // blank frame that looks like zero error.
        // The ranges are 0..1 here, so (0.25, 0.5) sits mid-left of the frame.
        chart.plotting_area().draw(&Text::new(
            "no segment bin with at least 3 segments",
            (0.25, 0.5),
            (FONT, 20).into_font().color(&BLACK),
        ))?;
        return Ok(());
    }
    chart
        .draw_series(LineSeries::new(points.iter().copied(), colour.stroke_width(3)))?
        .label(label)
        .legend(legend_line(colour));
    chart.draw_series(points.iter().map(|&p| Circle::new(p, 5, colour.filled())))?;
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FONT, 18))
        .draw()?;
    Ok(())
}

/// Creates the plot folder; a file in its place is named as such (not "File exists").
fn plot_folder(dir: &Path) -> Result<()> {
    if dir.exists() && !dir.is_dir() {
        return Err(Error::file(dir, "is a file; --plot takes a folder for the plots"));
    }
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))
}
