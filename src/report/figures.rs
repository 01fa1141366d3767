//! Figures of `nbv report`, drawn with `plotters`: every figure as SVG and PNG, text in DejaVu
//! Sans (embedded in the binary, so no system font is needed), ticks at round values, the legend
//! in its own strip beside the data, one colour per planner throughout.

use std::path::Path;

use anyhow::{anyhow, Context, Result};
use nalgebra::Vector3;
use plotters::coord::Shift;
use plotters::prelude::*;

/// The embedded font's family name (plotters resolves `sans-serif` to the registered face).
pub(crate) const FONT: &str = "sans-serif";
/// Width of the legend strip, pixels.
const LEGEND_W: u32 = 190;
/// Silhouette cell of the plant outline, metres.
const OUTLINE_CELL_M: f64 = 0.004;

/// Registers DejaVu Sans with plotters' text renderer (once per process).
pub(crate) fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The embedded face is a valid TrueType font; a failure here would be a packaging bug.
        plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular())
            .unwrap_or_else(|_| panic!("the embedded DejaVu Sans does not parse"));
    });
}

/// One planner's curve: mean and 95 % confidence band per view.
pub struct Curve {
    /// Legend text.
    pub label: String,
    /// Line and band colour.
    pub color: RGBColor,
    /// View indices.
    pub x: Vec<f64>,
    /// Mean at each view.
    pub mean: Vec<f64>,
    /// Lower and upper edge of the 95 % band at each view.
    pub band: Vec<(f64, f64)>,
}

/// A metric against views, one curve per planner.
pub struct MetricFigure {
    /// Title above the plot.
    pub title: String,
    /// Value axis label, with its unit.
    pub y_label: String,
    /// The curves.
    pub curves: Vec<Curve>,
    /// The value axis never extends past these bounds (0–100 for percentages).
    pub clamp: Option<(f64, f64)>,
    /// What the horizontal axis counts.
    pub x_axis: XAxis,
}

/// The horizontal axis of a [`MetricFigure`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum XAxis {
    /// The view index (integer ticks).
    #[default]
    Views,
    /// The camera's path so far, metres.
    PathM,
}

/// A camera path of one planner in the trajectory figure.
pub struct CameraPath {
    /// Legend text.
    pub label: String,
    /// Colour.
    pub color: RGBColor,
    /// Camera positions at views 0, 1, …, metres.
    pub points: Vec<Vector3<f64>>,
}

/// What the trajectory figure shows besides the paths.
pub struct SceneSketch {
    /// Triangles of the plant (or props), metres, for the grey outline.
    pub triangles: Vec<[Vector3<f64>; 3]>,
    /// ROI centre, metres.
    pub roi_centre_m: Vector3<f64>,
    /// ROI edge, metres.
    pub roi_edge_m: f64,
    /// The true target, metres.
    pub target_m: Vector3<f64>,
}

/// The trajectory figure: top (x–y) and side (x–z) views of one trial.
pub struct TrajectoryFigure {
    /// Title above the panels.
    pub title: String,
    /// The scene.
    pub scene: SceneSketch,
    /// One path per planner.
    pub paths: Vec<CameraPath>,
}

/// One planner variant in the trade-off figure: its path and its coverage with a 95 % interval.
pub struct TradeoffPoint {
    /// Short mark drawn beside the point and repeated in the legend ("1", "2", …).
    pub mark: String,
    /// Legend text.
    pub label: String,
    /// Colour (the planner's).
    pub color: RGBColor,
    /// Mean trajectory length, metres.
    pub x: f64,
    /// Mean ROI coverage, per cent.
    pub y: f64,
    /// Half-width of the 95 % confidence interval of `y`.
    pub y_half_width: f64,
}

/// Coverage against path length after the last view, one point per planner variant.
pub struct TradeoffFigure {
    /// Title above the plot.
    pub title: String,
    /// The points.
    pub points: Vec<TradeoffPoint>,
    /// The region a planner is asked to reach: path ≤ .0 metres and coverage ≥ .1 per cent,
    /// shaded.
    pub target: Option<(f64, f64)>,
    /// Note under the legend.
    pub note: String,
}

/// Draws a trade-off figure to `<stem>.svg` and `<stem>.png`.
pub fn tradeoff_figure(stem: &Path, fig: &TradeoffFigure) -> Result<()> {
    write_both(stem, (1000, 520), |a| draw_tradeoff(a, fig), |a| draw_tradeoff(a, fig))
}

fn draw_tradeoff<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, fig: &TradeoffFigure) -> Result<()> {
    const LEGEND: u32 = 400;
    root.fill(&WHITE).map_err(err)?;
    let (w, _) = root.dim_in_pixel();
    let (plot, legend) = root.split_horizontally(w - LEGEND);
    let fold = |f: fn(f64, f64) -> f64, init: f64, v: &mut dyn Iterator<Item = f64>| v.fold(init, f);
    let xs = || fig.points.iter().map(|p| p.x).chain(fig.target.map(|t| t.0));
    let ys =
        || fig.points.iter().flat_map(|p| [p.y - p.y_half_width, p.y + p.y_half_width]).chain(fig.target.map(|t| t.1));
    let (x_lo, x_hi) = (fold(f64::min, f64::MAX, &mut xs()), fold(f64::max, f64::MIN, &mut xs()));
    let (y_lo, y_hi) = (fold(f64::min, f64::MAX, &mut ys()), fold(f64::max, f64::MIN, &mut ys()));
    let (x_lo, x_hi, y_lo, y_hi) =
        if x_lo <= x_hi && y_lo <= y_hi { (x_lo, x_hi, y_lo, y_hi) } else { (0.0, 1.0, 0.0, 1.0) };
    let x_step = tick_step((x_hi - x_lo).max(1e-3), 6.0);
    let y_step = tick_step((y_hi - y_lo).max(1e-3), 6.0);
    let (x_lo, x_hi) = ((x_lo / x_step).floor() * x_step, (x_hi / x_step).ceil() * x_step);
    let (y_lo, y_hi) = ((y_lo / y_step).floor() * y_step, (y_hi / y_step).ceil() * y_step);
    let mut chart = ChartBuilder::on(&plot)
        .caption(&fig.title, (FONT, 19))
        .margin(12)
        .x_label_area_size(46)
        .y_label_area_size(62)
        .build_cartesian_2d(x_lo..x_hi, y_lo..y_hi)
        .map_err(err)?;
    let (x_dec, y_dec) = (decimals(x_step), decimals(y_step));
    chart
        .configure_mesh()
        .x_desc("Trajectory distance after the last view (m)")
        .y_desc("ROI coverage after the last view (%)")
        .x_labels(((x_hi - x_lo) / x_step).round() as usize + 1)
        .y_labels(((y_hi - y_lo) / y_step).round() as usize + 1)
        .x_label_formatter(&|x| tick_label(*x, x_dec))
        .y_label_formatter(&|y| tick_label(*y, y_dec))
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 15))
        .bold_line_style(RGBColor(220, 220, 220))
        .max_light_lines(0)
        .draw()
        .map_err(err)?;
    if let Some((x_max, y_min)) = fig.target {
        let shade = RGBColor(44, 160, 44).mix(0.10).filled();
        chart.draw_series(std::iter::once(Rectangle::new([(x_lo, y_min), (x_max, y_hi)], shade))).map_err(err)?;
    }
    for p in &fig.points {
        let bar = vec![(p.x, p.y - p.y_half_width), (p.x, p.y + p.y_half_width)];
        chart.draw_series(LineSeries::new(bar, p.color.stroke_width(2))).map_err(err)?;
        chart.draw_series(std::iter::once(Circle::new((p.x, p.y), 5, p.color.filled()))).map_err(err)?;
    }
    let mark_style = TextStyle::from((FONT, 14).into_font()).color(&BLACK);
    for p in &fig.points {
        let (px, py) = chart.backend_coord(&(p.x, p.y));
        plot.draw(&Text::new(p.mark.clone(), (px + 7, py - 16), mark_style.clone())).map_err(err)?;
    }
    let style = TextStyle::from((FONT, 13).into_font()).color(&BLACK);
    for (i, p) in fig.points.iter().enumerate() {
        let y = 40 + 22 * i as i32;
        legend.draw(&Circle::new((12, y), 5, p.color.filled())).map_err(err)?;
        legend.draw(&Text::new(format!("{}  {}", p.mark, p.label), (24, y - 8), style.clone())).map_err(err)?;
    }
    let small = TextStyle::from((FONT, 12).into_font()).color(&RGBColor(90, 90, 90));
    for (k, line) in fig.note.lines().enumerate() {
        let y = 50 + 22 * fig.points.len() as i32 + 16 * k as i32;
        legend.draw(&Text::new(line.to_string(), (6, y), small.clone())).map_err(err)?;
    }
    Ok(())
}

/// Writes `<stem>.svg` and `<stem>.png` with the figure drawn by `draw`.
fn write_both(
    stem: &Path,
    size: (u32, u32),
    draw: impl Fn(&DrawingArea<SVGBackend, Shift>) -> Result<()>,
    draw_png: impl Fn(&DrawingArea<BitMapBackend, Shift>) -> Result<()>,
) -> Result<()> {
    register_font();
    let svg_path = stem.with_extension("svg");
    {
        let root = SVGBackend::new(&svg_path, size).into_drawing_area();
        draw(&root)?;
        root.present().map_err(|e| anyhow!("{e}")).with_context(|| format!("cannot write {}", svg_path.display()))?;
    }
    let mut rgb = vec![255u8; (size.0 * size.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area();
        draw_png(&root)?;
        root.present().map_err(|e| anyhow!("{e}"))?;
    }
    let png_path = stem.with_extension("png");
    let file = std::fs::File::create(&png_path).with_context(|| format!("cannot write {}", png_path.display()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), size.0, size.1);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header()?.write_image_data(&rgb).with_context(|| format!("cannot write {}", png_path.display()))?;
    Ok(())
}

/// Draws a metric figure to `<stem>.svg` and `<stem>.png`.
pub fn metric_figure(stem: &Path, fig: &MetricFigure) -> Result<()> {
    write_both(stem, (760, 440), |a| draw_metric(a, fig), |a| draw_metric(a, fig))
}

/// Draws a trajectory figure to `<stem>.svg` and `<stem>.png`.
pub fn trajectory_figure(stem: &Path, fig: &TrajectoryFigure) -> Result<()> {
    write_both(stem, (1000, 470), |a| draw_trajectories(a, fig), |a| draw_trajectories(a, fig))
}

/// A round tick step giving about `n` ticks over `span`.
fn tick_step(span: f64, n: f64) -> f64 {
    let raw = (span / n).max(1e-12);
    let mag = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 2.5, 5.0, 10.0].iter().map(|m| m * mag).find(|s| *s >= raw).unwrap_or(10.0 * mag)
}

/// Decimals that print every multiple of `step` exactly.
fn decimals(step: f64) -> usize {
    (0..6).find(|d| ((step * 10f64.powi(*d as i32)).round() - step * 10f64.powi(*d as i32)).abs() < 1e-9).unwrap_or(6)
}

/// A tick label with `dec` decimals; values that round to zero print as "0", never "-0.0".
fn tick_label(v: f64, dec: usize) -> String {
    let text = format!("{v:.dec$}");
    if text.trim_start_matches('-').chars().all(|c| c == '0' || c == '.') {
        format!("{:.dec$}", 0.0)
    } else {
        text
    }
}

/// The value range: the data's, widened to whole tick steps, inside `clamp`.
fn value_range(fig: &MetricFigure) -> (f64, f64, f64) {
    let vals = fig.curves.iter().flat_map(|c| c.band.iter().flat_map(|(l, h)| [*l, *h]).chain(c.mean.iter().copied()));
    let (mut lo, mut hi) = vals.filter(|v| v.is_finite()).fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
    if lo > hi {
        (lo, hi) = (0.0, 1.0);
    }
    if hi - lo < 1e-9 {
        hi = lo + 1.0;
    }
    let step = tick_step(hi - lo, 6.0);
    let (mut lo, mut hi) = ((lo / step).floor() * step, (hi / step).ceil() * step);
    if let Some((a, b)) = fig.clamp {
        lo = lo.max(a);
        hi = hi.min(b);
    }
    (lo, hi, step)
}

fn err<E: std::error::Error + Send + Sync>(e: DrawingAreaErrorKind<E>) -> anyhow::Error {
    anyhow!("drawing failed: {e}")
}

/// The legend strip: a swatch and the label per entry, then a note.
fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[(String, RGBColor)],
    note: &str,
) -> Result<()> {
    let style = TextStyle::from((FONT, 15).into_font()).color(&BLACK);
    for (i, (label, color)) in entries.iter().enumerate() {
        let y = 62 + 26 * i as i32;
        area.draw(&PathElement::new(vec![(6, y), (32, y)], color.stroke_width(3))).map_err(err)?;
        area.draw(&Circle::new((19, y), 3, color.filled())).map_err(err)?;
        area.draw(&Text::new(label.clone(), (40, y - 9), style.clone())).map_err(err)?;
    }
    let small = TextStyle::from((FONT, 12).into_font()).color(&RGBColor(90, 90, 90));
    for (k, line) in note.lines().enumerate() {
        let y = 72 + 26 * entries.len() as i32 + 16 * k as i32;
        area.draw(&Text::new(line.to_string(), (6, y), small.clone())).map_err(err)?;
    }
    Ok(())
}

fn draw_metric<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, fig: &MetricFigure) -> Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let (w, _) = root.dim_in_pixel();
    let (plot, legend) = root.split_horizontally(w - LEGEND_W);
    let x_max = fig.curves.iter().flat_map(|c| c.x.iter().copied()).fold(1.0, f64::max);
    let (lo, hi, step) = value_range(fig);
    let (x_step, x_desc, x_dec) = match fig.x_axis {
        XAxis::Views => (tick_step(x_max, 10.0).max(1.0), "Views", 0),
        XAxis::PathM => {
            let step = tick_step(x_max, 10.0);
            (step, "Camera path so far (m)", decimals(step))
        }
    };
    let mut chart = ChartBuilder::on(&plot)
        .caption(&fig.title, (FONT, 19))
        .margin(12)
        .x_label_area_size(46)
        .y_label_area_size(62)
        .build_cartesian_2d(0f64..x_max, lo..hi)
        .map_err(err)?;
    let y_dec = decimals(step);
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(fig.y_label.as_str())
        .x_labels((x_max / x_step) as usize + 1)
        .y_labels(((hi - lo) / step).round() as usize + 1)
        .x_label_formatter(&|x| tick_label(*x, x_dec))
        .y_label_formatter(&|y| tick_label(*y, y_dec))
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 15))
        .bold_line_style(RGBColor(220, 220, 220))
        .max_light_lines(0)
        .draw()
        .map_err(err)?;
    for c in &fig.curves {
        let mut outline: Vec<(f64, f64)> = c.x.iter().zip(&c.band).map(|(x, b)| (*x, b.1.min(hi))).collect();
        outline.extend(c.x.iter().zip(&c.band).rev().map(|(x, b)| (*x, b.0.max(lo))));
        chart.draw_series(std::iter::once(Polygon::new(outline, c.color.mix(0.16).filled()))).map_err(err)?;
    }
    for c in &fig.curves {
        let pts: Vec<(f64, f64)> =
            c.x.iter().copied().zip(c.mean.iter().copied()).filter(|p| p.1.is_finite()).collect();
        chart.draw_series(LineSeries::new(pts.clone(), c.color.stroke_width(2))).map_err(err)?;
        chart.draw_series(pts.into_iter().map(|p| Circle::new(p, 3, c.color.filled()))).map_err(err)?;
    }
    let entries: Vec<(String, RGBColor)> = fig.curves.iter().map(|c| (c.label.clone(), c.color)).collect();
    draw_legend(&legend, &entries, "Shaded: 95 % confidence\ninterval of the mean")
}

/// Cells of a `cell`-sized grid covered by the triangles projected onto axes (a, b), merged
/// into runs along a: (a0, a1, b0, b1) rectangles.
fn silhouette(
    tris: &[[Vector3<f64>; 3]],
    axes: (usize, usize),
    window: ((f64, f64), (f64, f64)),
    cell: f64,
) -> Vec<[f64; 4]> {
    let ((a_lo, a_hi), (b_lo, b_hi)) = window;
    let (na, nb) = (((a_hi - a_lo) / cell).ceil() as usize, ((b_hi - b_lo) / cell).ceil() as usize);
    let mut filled = vec![false; na * nb];
    for t in tris {
        let p: [(f64, f64); 3] = std::array::from_fn(|k| (t[k][axes.0], t[k][axes.1]));
        let (amin, amax) =
            (p.iter().map(|q| q.0).fold(f64::MAX, f64::min), p.iter().map(|q| q.0).fold(f64::MIN, f64::max));
        let (bmin, bmax) =
            (p.iter().map(|q| q.1).fold(f64::MAX, f64::min), p.iter().map(|q| q.1).fold(f64::MIN, f64::max));
        if amax < a_lo || amin > a_hi || bmax < b_lo || bmin > b_hi {
            continue;
        }
        let cell_of =
            |v: f64, lo: f64, n: usize| (((v - lo) / cell).floor().max(0.0) as usize).min(n.saturating_sub(1));
        let area = (p[1].0 - p[0].0) * (p[2].1 - p[0].1) - (p[2].0 - p[0].0) * (p[1].1 - p[0].1);
        for i in cell_of(amin, a_lo, na)..=cell_of(amax, a_lo, na) {
            for j in cell_of(bmin, b_lo, nb)..=cell_of(bmax, b_lo, nb) {
                let c = (a_lo + (i as f64 + 0.5) * cell, b_lo + (j as f64 + 0.5) * cell);
                // A triangle seen edge-on (zero area) still covers the cells its edges cross.
                let inside = if area.abs() < 1e-12 {
                    i == cell_of(p[0].0, a_lo, na) && j == cell_of(p[0].1, b_lo, nb)
                } else {
                    let side = |u: (f64, f64), v: (f64, f64)| (v.0 - u.0) * (c.1 - u.1) - (c.0 - u.0) * (v.1 - u.1);
                    let s = [side(p[0], p[1]), side(p[1], p[2]), side(p[2], p[0])];
                    s.iter().all(|x| *x >= 0.0) || s.iter().all(|x| *x <= 0.0)
                };
                filled[j * na + i] |= inside;
            }
        }
    }
    let mut rects = Vec::new();
    for j in 0..nb {
        let mut i = 0;
        while i < na {
            if filled[j * na + i] {
                let start = i;
                while i < na && filled[j * na + i] {
                    i += 1;
                }
                let (b0, b1) = (b_lo + j as f64 * cell, b_lo + (j + 1) as f64 * cell);
                rects.push([a_lo + start as f64 * cell, a_lo + i as f64 * cell, b0, b1]);
            } else {
                i += 1;
            }
        }
    }
    rects
}

fn draw_trajectories<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, fig: &TrajectoryFigure) -> Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let (w, _) = root.dim_in_pixel();
    let (panels, legend) = root.split_horizontally(w - LEGEND_W);
    let titled = panels.titled(&fig.title, (FONT, 19)).map_err(err)?;
    let halves = titled.split_evenly((1, 2));
    let s = &fig.scene;
    for (panel, (axes, name)) in halves.iter().zip([((0, 1), "Top view"), ((0, 2), "Side view")]) {
        // A square window around the cameras, the ROI and the plant in front of them: equal
        // scales on both axes, so the geometry is not distorted.
        let pts: Vec<(f64, f64)> = fig
            .paths
            .iter()
            .flat_map(|p| p.points.iter().map(|q| (q[axes.0], q[axes.1])))
            .chain([(s.roi_centre_m[axes.0], s.roi_centre_m[axes.1])])
            .collect();
        let (amin, amax) = pts.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
        let (bmin, bmax) = pts.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.1), b.max(p.1)));
        let span = ((amax - amin).max(bmax - bmin) + 0.16).max(0.3);
        let (ac, bc) = ((amin + amax) / 2.0 + 0.04, (bmin + bmax) / 2.0);
        let (a_rng, b_rng) = ((ac - span / 2.0, ac + span / 2.0), (bc - span / 2.0, bc + span / 2.0));
        let b_name = if axes.1 == 1 { "y (m)" } else { "z (m)" };
        let mut chart = ChartBuilder::on(panel)
            .caption(name, (FONT, 16))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(52)
            .build_cartesian_2d(a_rng.0..a_rng.1, b_rng.0..b_rng.1)
            .map_err(err)?;
        let step = tick_step(span, 5.0);
        let dec = decimals(step);
        chart
            .configure_mesh()
            .x_desc("x (m)")
            .y_desc(b_name)
            .x_labels((span / step) as usize + 1)
            .y_labels((span / step) as usize + 1)
            .x_label_formatter(&|v| tick_label(*v, dec))
            .y_label_formatter(&|v| tick_label(*v, dec))
            .label_style((FONT, 13))
            .axis_desc_style((FONT, 14))
            .bold_line_style(RGBColor(228, 228, 228))
            .max_light_lines(0)
            .draw()
            .map_err(err)?;
        let grey = RGBColor(150, 175, 150).mix(0.55).filled();
        chart
            .draw_series(
                silhouette(&s.triangles, axes, (a_rng, b_rng), OUTLINE_CELL_M)
                    .into_iter()
                    .map(|r| Rectangle::new([(r[0], r[2]), (r[1], r[3])], grey)),
            )
            .map_err(err)?;
        let h = s.roi_edge_m / 2.0;
        let (ra, rb) = (s.roi_centre_m[axes.0], s.roi_centre_m[axes.1]);
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(ra - h, rb - h), (ra + h, rb + h)],
                RGBColor(200, 30, 30).stroke_width(2),
            )))
            .map_err(err)?;
        chart
            .draw_series(std::iter::once(Cross::new(
                (s.target_m[axes.0], s.target_m[axes.1]),
                5,
                RGBColor(200, 30, 30).stroke_width(2),
            )))
            .map_err(err)?;
        for p in &fig.paths {
            let line: Vec<(f64, f64)> = p.points.iter().map(|q| (q[axes.0], q[axes.1])).collect();
            chart.draw_series(LineSeries::new(line.clone(), p.color.stroke_width(2))).map_err(err)?;
            chart.draw_series(line.iter().map(|q| Circle::new(*q, 3, p.color.filled()))).map_err(err)?;
            if let Some(first) = line.first() {
                chart.draw_series(std::iter::once(Circle::new(*first, 6, BLACK.stroke_width(2)))).map_err(err)?;
            }
            if let Some(last) = line.last() {
                chart.draw_series(std::iter::once(TriangleMarker::new(*last, 7, p.color.filled()))).map_err(err)?;
            }
        }
    }
    let entries: Vec<(String, RGBColor)> = fig.paths.iter().map(|p| (p.label.clone(), p.color)).collect();
    draw_legend(
        &legend,
        &entries,
        "Black ring: view 0\nTriangle: last view\nRed square: ROI\nRed cross: true target\nGreen: plant or props,\nprojected",
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round() {
        assert_eq!(tick_step(100.0, 6.0), 20.0);
        assert_eq!(tick_step(0.35, 5.0), 0.1);
        assert_eq!(tick_step(1.2, 6.0), 0.2);
        assert_eq!(decimals(20.0), 0);
        assert_eq!(decimals(0.25), 2);
        assert_eq!(decimals(0.1), 1);
        assert_eq!(tick_label(-0.0000001, 1), "0.0");
        assert_eq!(tick_label(-0.2, 1), "-0.2");
    }

    #[test]
    fn a_triangle_fills_its_cells() {
        let t = [Vector3::new(0.0, 0.0, 0.0), Vector3::new(0.1, 0.0, 0.0), Vector3::new(0.0, 0.1, 0.0)];
        let rects = silhouette(&[t], (0, 1), ((0.0, 0.1), (0.0, 0.1)), 0.01);
        let cells: f64 = rects.iter().map(|r| ((r[1] - r[0]) / 0.01).round()).sum();
        // Half the 100 cells, give or take the diagonal's.
        assert!((45.0..=55.0).contains(&cells), "{cells}");
    }
}
