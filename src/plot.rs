//! Minimal PNG line charts (no system fonts needed: a built-in 5 × 7 pixel font).

use std::path::Path;

use anyhow::{Context, Result};

/// An RGB raster.
pub struct Canvas {
    width: usize,
    height: usize,
    pixels: Vec<[u8; 3]>,
}

/// Glyphs of the built-in font: 7 rows of 5 bits, most significant bit on the left.
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        'A' => [0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'B' => [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E],
        'C' => [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E],
        'D' => [0x1C, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1C],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'G' => [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F],
        'H' => [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'I' => [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'P' => [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10],
        'Q' => [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        'T' => [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A],
        'X' => [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        '.' => [0, 0, 0, 0, 0, 0x0C, 0x0C],
        ',' => [0, 0, 0, 0, 0x0C, 0x04, 0x08],
        '-' => [0, 0, 0, 0x1F, 0, 0, 0],
        '+' => [0, 0x04, 0x04, 0x1F, 0x04, 0x04, 0],
        '%' => [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        '/' => [0, 0x01, 0x02, 0x04, 0x08, 0x10, 0],
        ':' => [0, 0x0C, 0x0C, 0, 0x0C, 0x0C, 0],
        '=' => [0, 0, 0x1F, 0, 0x1F, 0, 0],
        '_' => [0, 0, 0, 0, 0, 0, 0x1F],
        _ => [0; 7],
    }
}

impl Canvas {
    /// A white canvas.
    pub fn new(width: usize, height: usize) -> Self {
        Self { width, height, pixels: vec![[255; 3]; width * height] }
    }

    fn blend(&mut self, x: i64, y: i64, c: [u8; 3], alpha: f64) {
        if x < 0 || y < 0 || x >= self.width as i64 || y >= self.height as i64 {
            return;
        }
        let p = &mut self.pixels[y as usize * self.width + x as usize];
        for k in 0..3 {
            p[k] = (p[k] as f64 * (1.0 - alpha) + c[k] as f64 * alpha).round() as u8;
        }
    }

    /// A line of `thickness` pixels.
    pub fn line(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, c: [u8; 3], thickness: i64) {
        let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
        for i in 0..=n {
            let t = i as f64 / n as f64;
            let (x, y) = (x0 + (x1 - x0) * t, y0 + (y1 - y0) * t);
            for dx in 0..thickness {
                for dy in 0..thickness {
                    self.blend(x.round() as i64 + dx - thickness / 2, y.round() as i64 + dy - thickness / 2, c, 1.0);
                }
            }
        }
    }

    /// Fills the vertical band between `lower` and `upper` (same x samples) with transparency.
    pub fn band(&mut self, xs: &[f64], lower: &[f64], upper: &[f64], c: [u8; 3], alpha: f64) {
        for w in 0..xs.len().saturating_sub(1) {
            let (xa, xb) = (xs[w], xs[w + 1]);
            for x in xa.round() as i64..=xb.round() as i64 {
                let t = if xb > xa { ((x as f64 - xa) / (xb - xa)).clamp(0.0, 1.0) } else { 0.0 };
                let lo = lower[w] + (lower[w + 1] - lower[w]) * t;
                let hi = upper[w] + (upper[w + 1] - upper[w]) * t;
                for y in hi.min(lo).round() as i64..=hi.max(lo).round() as i64 {
                    self.blend(x, y, c, alpha);
                }
            }
        }
    }

    /// A filled square marker.
    pub fn marker(&mut self, x: f64, y: f64, c: [u8; 3], size: i64) {
        for dx in -size..=size {
            for dy in -size..=size {
                self.blend(x.round() as i64 + dx, y.round() as i64 + dy, c, 1.0);
            }
        }
    }

    /// Text in the built-in font, `scale` pixels per font pixel, top-left at (x, y).
    pub fn text(&mut self, x: f64, y: f64, s: &str, c: [u8; 3], scale: i64) {
        for (i, ch) in s.chars().enumerate() {
            let g = glyph(ch);
            for (row, bits) in g.iter().enumerate() {
                for col in 0..5 {
                    if bits >> (4 - col) & 1 == 1 {
                        for sx in 0..scale {
                            for sy in 0..scale {
                                self.blend(
                                    x as i64 + (i as i64 * 6 + col) * scale + sx,
                                    y as i64 + row as i64 * scale + sy,
                                    c,
                                    1.0,
                                );
                            }
                        }
                    }
                }
            }
        }
    }

    /// Width in pixels of `s` at `scale`.
    pub fn text_width(s: &str, scale: i64) -> f64 {
        (s.chars().count() as i64 * 6 * scale) as f64
    }

    /// Writes the canvas as a PNG file.
    pub fn save_png(&self, path: &Path) -> Result<()> {
        let file = std::fs::File::create(path).with_context(|| format!("cannot write {}", path.display()))?;
        let mut enc = png::Encoder::new(std::io::BufWriter::new(file), self.width as u32, self.height as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().context("PNG header")?;
        let data: Vec<u8> = self.pixels.iter().flatten().copied().collect();
        w.write_image_data(&data).context("PNG data")?;
        Ok(())
    }
}

/// One series of a chart: mean values and an optional confidence band.
pub struct Series {
    /// Legend label.
    pub label: String,
    /// Line colour.
    pub color: [u8; 3],
    /// x values.
    pub x: Vec<f64>,
    /// y values.
    pub y: Vec<f64>,
    /// (lower, upper) of the band, same length as `y`.
    pub band: Option<(Vec<f64>, Vec<f64>)>,
}

/// A line chart with axes, ticks, title, axis labels and legend.
pub fn line_chart(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    connect: bool,
) -> Result<()> {
    let (w, h) = (900usize, 560usize);
    let (left, right, top, bottom) = (90.0, 30.0, 60.0, 70.0);
    let mut c = Canvas::new(w, h);
    let all_x = series.iter().flat_map(|s| s.x.iter().copied());
    let all_y = series
        .iter()
        .flat_map(|s| s.y.iter().copied().chain(s.band.iter().flat_map(|(l, u)| l.iter().chain(u.iter()).copied())));
    let (mut x0, mut x1) = all_x.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    let (mut y0, mut y1) =
        all_y.filter(|v| v.is_finite()).fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    if !x0.is_finite() {
        (x0, x1) = (0.0, 1.0);
    }
    if !y0.is_finite() {
        (y0, y1) = (0.0, 1.0);
    }
    if x1 - x0 < 1e-12 {
        x1 = x0 + 1.0;
    }
    let pad = (y1 - y0).max(1e-9) * 0.08;
    (y0, y1) = (y0 - pad, y1 + pad);
    let px = |x: f64| left + (x - x0) / (x1 - x0) * (w as f64 - left - right);
    let py = |y: f64| h as f64 - bottom - (y - y0) / (y1 - y0) * (h as f64 - top - bottom);
    let axis = [60, 60, 60];
    let grid = [225, 225, 225];
    for i in 0..=5 {
        let yv = y0 + (y1 - y0) * i as f64 / 5.0;
        c.line(left, py(yv), w as f64 - right, py(yv), grid, 1);
        let label = format_tick(yv, (y1 - y0) / 5.0);
        c.text(left - 8.0 - Canvas::text_width(&label, 2), py(yv) - 7.0, &label, axis, 2);
        let xv = x0 + (x1 - x0) * i as f64 / 5.0;
        c.line(px(xv), top, px(xv), h as f64 - bottom, grid, 1);
        let label = format_tick(xv, (x1 - x0) / 5.0);
        c.text(px(xv) - Canvas::text_width(&label, 2) / 2.0, h as f64 - bottom + 10.0, &label, axis, 2);
    }
    c.line(left, h as f64 - bottom, w as f64 - right, h as f64 - bottom, axis, 2);
    c.line(left, top, left, h as f64 - bottom, axis, 2);
    c.text(left, 18.0, title, [20, 20, 20], 3);
    c.text((w as f64 - Canvas::text_width(x_label, 2)) / 2.0, h as f64 - 30.0, x_label, axis, 2);
    c.text(8.0, top - 22.0, y_label, axis, 2);
    for s in series {
        let xs: Vec<f64> = s.x.iter().map(|&x| px(x)).collect();
        if let Some((lo, hi)) = &s.band {
            let lo: Vec<f64> = lo.iter().map(|&y| py(y)).collect();
            let hi: Vec<f64> = hi.iter().map(|&y| py(y)).collect();
            c.band(&xs, &lo, &hi, s.color, 0.18);
        }
        for i in 0..s.x.len() {
            if connect && i + 1 < s.x.len() {
                c.line(xs[i], py(s.y[i]), xs[i + 1], py(s.y[i + 1]), s.color, 3);
            }
            c.marker(xs[i], py(s.y[i]), s.color, 3);
        }
    }
    for (i, s) in series.iter().enumerate() {
        let (lx, ly) = (w as f64 - right - 260.0, top + 10.0 + i as f64 * 24.0);
        c.line(lx, ly + 7.0, lx + 30.0, ly + 7.0, s.color, 4);
        c.text(lx + 40.0, ly, &s.label, [20, 20, 20], 2);
    }
    c.save_png(path)
}

/// A tick label with enough decimals to tell ticks `step` apart.
fn format_tick(v: f64, step: f64) -> String {
    let decimals = if step >= 1.0 { 0 } else { (-step.log10()).ceil().max(0.0) as usize + 1 };
    format!("{v:.*}", decimals.min(4))
}
