//! A small line plotter that writes PNG files: axes, "nice" ticks with numbers, a light grid,
//! one colour per series, an optional logarithmic x axis, a title, axis labels and a legend,
//! all text drawn with a built-in 5×7 bitmap font. Used for the bandit curves and the
//! learning curves.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use anyhow::{bail, Context, Result};

/// One line of a plot: its legend label and its (x, y) points, drawn in order. Non-finite
/// points (and, with a log x axis, points with x ≤ 0) break the line.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// The legend text.
    pub label: String,
    /// The points, in drawing order.
    pub points: Vec<(f64, f64)>,
}

/// Layout and axis options for [`line_plot_with`].
#[derive(Clone, Debug, PartialEq)]
pub struct PlotOptions {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Logarithmic x axis (decades labelled, minor ticks at 2..9).
    pub log_x: bool,
    /// Fixed x range instead of the data's.
    pub x_range: Option<(f64, f64)>,
    /// Fixed y range instead of the data's (rounded out to ticks).
    pub y_range: Option<(f64, f64)>,
    /// Indices of the series to draw dashed (e.g. theoretical bounds).
    pub dashed: Vec<usize>,
}

impl Default for PlotOptions {
    fn default() -> Self {
        Self {
            width: 1000,
            height: 640,
            log_x: false,
            x_range: None,
            y_range: None,
            dashed: Vec::new(),
        }
    }
}

/// Writes a line plot of `series` to the PNG file `path` (parent directories are created).
pub fn line_plot(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> Result<()> {
    line_plot_with(
        path,
        title,
        x_label,
        y_label,
        series,
        &PlotOptions::default(),
    )
}

/// [`line_plot`] with layout and axis options.
pub fn line_plot_with(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    opts: &PlotOptions,
) -> Result<()> {
    let canvas = render(title, x_label, y_label, series, opts)?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("creating plot directory {}", dir.display()))?;
    }
    let file =
        File::create(path).with_context(|| format!("creating plot file {}", path.display()))?;
    let mut enc = png::Encoder::new(BufWriter::new(file), canvas.width, canvas.height);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc
        .write_header()
        .with_context(|| format!("writing PNG header to {}", path.display()))?;
    writer
        .write_image_data(&canvas.pixels)
        .with_context(|| format!("writing PNG data to {}", path.display()))?;
    writer
        .finish()
        .with_context(|| format!("finishing PNG {}", path.display()))?;
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Rendering.

type Rgb = [u8; 3];

const WHITE: Rgb = [255, 255, 255];
const BLACK: Rgb = [0, 0, 0];
const GRID: Rgb = [225, 225, 225];
const GRID_MINOR: Rgb = [242, 242, 242];
const LEGEND_BORDER: Rgb = [150, 150, 150];

/// Series colours, chosen to be distinct from each other on white.
const PALETTE: [Rgb; 10] = [
    [0, 90, 200],
    [215, 45, 30],
    [0, 145, 65],
    [235, 140, 0],
    [125, 55, 180],
    [0, 170, 190],
    [150, 95, 40],
    [215, 55, 155],
    [95, 95, 95],
    [140, 165, 0],
];

/// Text scale (pixels per font pixel) for the title and for everything else.
const TITLE_SCALE: i32 = 3;
const TEXT_SCALE: i32 = 2;

struct Canvas {
    width: u32,
    height: u32,
    pixels: Vec<u8>,
}

impl Canvas {
    fn new(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            pixels: vec![255; width as usize * height as usize * 3],
        }
    }

    fn set(&mut self, x: i32, y: i32, c: Rgb) {
        if x < 0 || y < 0 || x >= self.width as i32 || y >= self.height as i32 {
            return;
        }
        let i = (y as usize * self.width as usize + x as usize) * 3;
        self.pixels[i..i + 3].copy_from_slice(&c);
    }

    fn fill_rect(&mut self, x: i32, y: i32, w: i32, h: i32, c: Rgb) {
        for yy in y..y + h {
            for xx in x..x + w {
                self.set(xx, yy, c);
            }
        }
    }

    fn hline(&mut self, x0: i32, x1: i32, y: i32, c: Rgb) {
        for x in x0.min(x1)..=x0.max(x1) {
            self.set(x, y, c);
        }
    }

    fn vline(&mut self, x: i32, y0: i32, y1: i32, c: Rgb) {
        for y in y0.min(y1)..=y0.max(y1) {
            self.set(x, y, c);
        }
    }

    /// Draws `text` with its top-left corner at (x, y).
    fn text(&mut self, x: i32, y: i32, text: &str, scale: i32, c: Rgb) {
        let mut cx = x;
        for ch in text.chars() {
            let (g, drop) = (glyph(ch), descent(ch));
            for (row, bits) in g.iter().enumerate() {
                let row = row as i32 + drop;
                for col in 0..5 {
                    if bits & (0b10000 >> col) != 0 {
                        self.fill_rect(cx + col * scale, y + row * scale, scale, scale, c);
                    }
                }
            }
            cx += ADVANCE * scale;
        }
    }

    /// Draws `text` rotated a quarter turn anticlockwise (reading bottom to top), with the
    /// bottom-left corner of the unrotated text at (x, y_bottom).
    fn text_up(&mut self, x: i32, y_bottom: i32, text: &str, scale: i32, c: Rgb) {
        let mut cursor = 0;
        for ch in text.chars() {
            let (g, drop) = (glyph(ch), descent(ch));
            for (row, bits) in g.iter().enumerate() {
                let row = row as i32 + drop;
                for col in 0..5 {
                    if bits & (0b10000 >> col) != 0 {
                        self.fill_rect(
                            x + row * scale,
                            y_bottom - (cursor + col + 1) * scale,
                            scale,
                            scale,
                            c,
                        );
                    }
                }
            }
            cursor += ADVANCE;
        }
    }

    /// A thick line from (x0, y0) to (x1, y1), only where `clip` contains the pixel. With
    /// `dash`, alternating on/off runs of that many pixels along the line, continuing the
    /// pattern from `*phase`.
    #[allow(clippy::too_many_arguments)]
    fn line(
        &mut self,
        (x0, y0): (f64, f64),
        (x1, y1): (f64, f64),
        c: Rgb,
        clip: &Rect,
        dash: Option<f64>,
        phase: &mut f64,
    ) {
        let len = ((x1 - x0).powi(2) + (y1 - y0).powi(2)).sqrt();
        let n = len.ceil().max(1.0) as usize;
        for i in 0..=n {
            let t = i as f64 / n as f64;
            let along = *phase + t * len;
            if let Some(d) = dash {
                if (along / d).floor() as i64 % 2 == 1 {
                    continue;
                }
            }
            let x = (x0 + t * (x1 - x0)).round() as i32;
            let y = (y0 + t * (y1 - y0)).round() as i32;
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                let (px, py) = (x + dx, y + dy);
                if clip.contains(px, py) {
                    self.set(px, py, c);
                }
            }
        }
        *phase += len;
    }
}

/// Pixel advance per character, in font pixels (5 wide plus 1 of spacing).
const ADVANCE: i32 = 6;

fn text_width(text: &str, scale: i32) -> i32 {
    let n = text.chars().count() as i32;
    if n == 0 {
        0
    } else {
        (n * ADVANCE - 1) * scale
    }
}

fn text_height(scale: i32) -> i32 {
    7 * scale
}

#[derive(Clone, Copy, Debug)]
struct Rect {
    x: i32,
    y: i32,
    w: i32,
    h: i32,
}

impl Rect {
    fn contains(&self, px: i32, py: i32) -> bool {
        px >= self.x && px < self.x + self.w && py >= self.y && py < self.y + self.h
    }
}

/// A linear or log-10 axis mapping data values onto a pixel span.
struct Axis {
    lo: f64,
    hi: f64,
    log: bool,
}

impl Axis {
    fn t(&self, v: f64) -> f64 {
        if self.log {
            (v.log10() - self.lo.log10()) / (self.hi.log10() - self.lo.log10())
        } else {
            (v - self.lo) / (self.hi - self.lo)
        }
    }
}

/// Tick positions with their labels.
struct Ticks {
    major: Vec<(f64, String)>,
    minor: Vec<f64>,
}

/// A step of 1, 2 or 5 times a power of ten giving about `target` intervals over `span`.
fn nice_step(span: f64, target: f64) -> f64 {
    let raw = span / target;
    let mag = 10f64.powf(raw.log10().floor());
    let f = raw / mag;
    let nice = if f < 1.5 {
        1.0
    } else if f < 3.5 {
        2.0
    } else if f < 7.5 {
        5.0
    } else {
        10.0
    };
    nice * mag
}

/// Formats a tick value with the decimals its step needs.
fn tick_label(v: f64, step: f64) -> String {
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10().floor()) as usize
    };
    let v = if v.abs() < step * 1e-9 { 0.0 } else { v };
    if v.abs() >= 1e6 {
        let e = v.abs().log10().floor();
        let m = v / 10f64.powf(e);
        if (m - m.round()).abs() < 1e-9 {
            format!("{}e{}", m.round(), e)
        } else {
            format!("{m:.1}e{e}")
        }
    } else {
        format!("{v:.decimals$}")
    }
}

fn linear_ticks(lo: f64, hi: f64, target: f64) -> (Ticks, f64) {
    let step = nice_step(hi - lo, target);
    let mut major = Vec::new();
    let mut k = (lo / step - 1e-9).ceil();
    while k * step <= hi + step * 1e-9 {
        let v = k * step;
        major.push((v, tick_label(v, step)));
        k += 1.0;
    }
    (
        Ticks {
            major,
            minor: Vec::new(),
        },
        step,
    )
}

fn log_ticks(lo: f64, hi: f64) -> Ticks {
    let (e0, e1) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
    let mut major = Vec::new();
    let mut minor = Vec::new();
    for e in e0..=e1 {
        let p = 10f64.powi(e);
        if p >= lo * (1.0 - 1e-9) && p <= hi * (1.0 + 1e-9) {
            let label = if (0..=6).contains(&e) {
                format!("{}", p as u64)
            } else {
                format!("1e{e}")
            };
            major.push((p, label));
        }
        for m in 2..=9 {
            let v = f64::from(m) * p;
            if v > lo && v < hi {
                minor.push(v);
            }
        }
    }
    Ticks { major, minor }
}

fn usable(p: (f64, f64), log_x: bool) -> bool {
    p.0.is_finite() && p.1.is_finite() && (!log_x || p.0 > 0.0)
}

fn data_range(series: &[Series], log_x: bool) -> Option<((f64, f64), (f64, f64))> {
    let mut xs = (f64::INFINITY, f64::NEG_INFINITY);
    let mut ys = (f64::INFINITY, f64::NEG_INFINITY);
    for &p in series
        .iter()
        .flat_map(|s| &s.points)
        .filter(|&&p| usable(p, log_x))
    {
        xs = (xs.0.min(p.0), xs.1.max(p.0));
        ys = (ys.0.min(p.1), ys.1.max(p.1));
    }
    (xs.0 <= xs.1).then_some((xs, ys))
}

/// Widens a degenerate range so that it has positive width.
fn widen(lo: f64, hi: f64, log: bool) -> (f64, f64) {
    if hi > lo {
        (lo, hi)
    } else if log {
        (lo / 10.0, hi * 10.0)
    } else {
        let d = if lo == 0.0 { 1.0 } else { lo.abs() * 0.1 };
        (lo - d, hi + d)
    }
}

fn render(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    opts: &PlotOptions,
) -> Result<Canvas> {
    if opts.width < 200 || opts.height < 150 {
        bail!("plot size {}x{} is too small", opts.width, opts.height);
    }
    let (dx, dy) = data_range(series, opts.log_x).unwrap_or(((1.0, 10.0), (0.0, 1.0)));
    let (xlo, xhi) = opts.x_range.unwrap_or(dx);
    let (ylo, yhi) = opts.y_range.unwrap_or(dy);
    if opts.log_x && xlo <= 0.0 {
        bail!("a log x axis needs a positive range, got {xlo}..{xhi}");
    }
    let (xlo, xhi) = widen(xlo, xhi, opts.log_x);
    let (ylo, yhi) = widen(ylo, yhi, false);

    // y: round the range out to whole ticks.
    let step = nice_step(yhi - ylo, 6.0);
    let (ylo, yhi) = (
        (ylo / step + 1e-9).floor() * step,
        (yhi / step - 1e-9).ceil() * step,
    );
    let (y_ticks, _) = linear_ticks(ylo, yhi, 6.0);
    let x_ticks = if opts.log_x {
        log_ticks(xlo, xhi)
    } else {
        linear_ticks(xlo, xhi, 8.0).0
    };
    let x_axis = Axis {
        lo: xlo,
        hi: xhi,
        log: opts.log_x,
    };
    let y_axis = Axis {
        lo: ylo,
        hi: yhi,
        log: false,
    };

    // Layout.
    let (w, h) = (opts.width as i32, opts.height as i32);
    let th = text_height(TEXT_SCALE);
    let y_tick_w = y_ticks
        .major
        .iter()
        .map(|(_, l)| text_width(l, TEXT_SCALE))
        .max()
        .unwrap_or(0);
    let left = 12 + th + 14 + y_tick_w + 10;
    let top = 16 + text_height(TITLE_SCALE) + 18;
    let bottom = 10 + th + 12 + th + 14;
    let last_x_label = x_ticks
        .major
        .last()
        .map_or(0, |(_, l)| text_width(l, TEXT_SCALE));
    let right = 20.max(last_x_label / 2 + 8);
    let plot = Rect {
        x: left,
        y: top,
        w: w - left - right,
        h: h - top - bottom,
    };
    if plot.w < 50 || plot.h < 50 {
        bail!("plot size {}x{} leaves no room for the axes", w, h);
    }
    let px = |v: f64| plot.x as f64 + x_axis.t(v) * (plot.w - 1) as f64;
    let py = |v: f64| (plot.y + plot.h - 1) as f64 - y_axis.t(v) * (plot.h - 1) as f64;

    let mut c = Canvas::new(opts.width, opts.height);

    // Grid.
    for &v in &x_ticks.minor {
        c.vline(
            px(v).round() as i32,
            plot.y,
            plot.y + plot.h - 1,
            GRID_MINOR,
        );
    }
    for (v, _) in &x_ticks.major {
        c.vline(px(*v).round() as i32, plot.y, plot.y + plot.h - 1, GRID);
    }
    for (v, _) in &y_ticks.major {
        c.hline(plot.x, plot.x + plot.w - 1, py(*v).round() as i32, GRID);
    }

    // Series.
    for (i, s) in series.iter().enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        let dash = opts.dashed.contains(&i).then_some(9.0);
        let mut phase = 0.0;
        let mut prev: Option<(f64, f64)> = None;
        for &p in &s.points {
            if !usable(p, opts.log_x) {
                prev = None;
                continue;
            }
            let q = (px(p.0), py(p.1));
            // Keep far-off-screen coordinates from producing huge loops.
            let q = (q.0.clamp(-1e5, 1e5), q.1.clamp(-1e5, 1e5));
            c.line(prev.unwrap_or(q), q, colour, &plot, dash, &mut phase);
            prev = Some(q);
        }
    }

    // Frame and ticks.
    let (x0, x1) = (plot.x - 1, plot.x + plot.w);
    let (y0, y1) = (plot.y - 1, plot.y + plot.h);
    c.hline(x0, x1, y0, BLACK);
    c.hline(x0, x1, y1, BLACK);
    c.vline(x0, y0, y1, BLACK);
    c.vline(x1, y0, y1, BLACK);
    for &v in &x_ticks.minor {
        c.vline(px(v).round() as i32, y1, y1 + 3, BLACK);
    }
    for (v, label) in &x_ticks.major {
        let x = px(*v).round() as i32;
        c.vline(x, y1, y1 + 6, BLACK);
        let lw = text_width(label, TEXT_SCALE);
        c.text(x - lw / 2, y1 + 10, label, TEXT_SCALE, BLACK);
    }
    for (v, label) in &y_ticks.major {
        let y = py(*v).round() as i32;
        c.hline(x0 - 6, x0, y, BLACK);
        let lw = text_width(label, TEXT_SCALE);
        c.text(x0 - 10 - lw, y - th / 2, label, TEXT_SCALE, BLACK);
    }

    // Title and axis labels.
    let tw = text_width(title, TITLE_SCALE);
    c.text((w - tw) / 2, 16, title, TITLE_SCALE, BLACK);
    let xw = text_width(x_label, TEXT_SCALE);
    c.text(
        plot.x + (plot.w - xw) / 2,
        y1 + 10 + th + 12,
        x_label,
        TEXT_SCALE,
        BLACK,
    );
    let yw = text_width(y_label, TEXT_SCALE);
    c.text_up(12, plot.y + (plot.h + yw) / 2, y_label, TEXT_SCALE, BLACK);

    draw_legend(&mut c, series, opts, &plot);
    Ok(c)
}

/// The legend box, in the plot corner where it hides the fewest drawn curve pixels.
fn draw_legend(c: &mut Canvas, series: &[Series], opts: &PlotOptions, plot: &Rect) {
    if series.is_empty() {
        return;
    }
    let th = text_height(TEXT_SCALE);
    let row_h = th + 8;
    let swatch = 28;
    let label_w = series
        .iter()
        .map(|s| text_width(&s.label, TEXT_SCALE))
        .max()
        .unwrap_or(0);
    let bw = 10 + swatch + 8 + label_w + 10;
    let bh = 8 + row_h * series.len() as i32;
    let margin = 10;
    let corners = [
        (plot.x + plot.w - bw - margin, plot.y + margin),
        (plot.x + margin, plot.y + margin),
        (plot.x + plot.w - bw - margin, plot.y + plot.h - bh - margin),
        (plot.x + margin, plot.y + plot.h - bh - margin),
    ];
    // Count the pixels already drawn (curves, not background or grid) under each box.
    let covered = |(bx, by): (i32, i32)| {
        let mut n = 0usize;
        for y in by.max(0)..(by + bh).min(c.height as i32) {
            for x in bx.max(0)..(bx + bw).min(c.width as i32) {
                let i = (y as usize * c.width as usize + x as usize) * 3;
                let px: Rgb = [c.pixels[i], c.pixels[i + 1], c.pixels[i + 2]];
                if px != WHITE && px != GRID && px != GRID_MINOR {
                    n += 1;
                }
            }
        }
        n
    };
    let (bx, by) = corners
        .iter()
        .copied()
        .min_by_key(|&corner| covered(corner))
        .expect("four corners");
    c.fill_rect(bx, by, bw, bh, WHITE);
    c.hline(bx, bx + bw - 1, by, LEGEND_BORDER);
    c.hline(bx, bx + bw - 1, by + bh - 1, LEGEND_BORDER);
    c.vline(bx, by, by + bh - 1, LEGEND_BORDER);
    c.vline(bx + bw - 1, by, by + bh - 1, LEGEND_BORDER);
    let whole = Rect {
        x: 0,
        y: 0,
        w: c.width as i32,
        h: c.height as i32,
    };
    for (i, s) in series.iter().enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        let y = by + 8 + row_h * i as i32;
        let mid = (y + th / 2) as f64 - 0.5;
        let dash = opts.dashed.contains(&i).then_some(6.0);
        let mut phase = 0.0;
        c.line(
            ((bx + 10) as f64, mid),
            ((bx + 10 + swatch) as f64, mid),
            colour,
            &whole,
            dash,
            &mut phase,
        );
        c.text(bx + 10 + swatch + 8, y, &s.label, TEXT_SCALE, BLACK);
    }
}

// ---------------------------------------------------------------------------------------------
// The 5×7 font: each glyph is 7 rows of 5 pixels, '#' set. Letters with a descender are
// drawn [`descent`] rows lower, so their 7 rows run from the x-height to below the baseline.

/// How many font rows below the normal cell top a glyph is drawn.
fn descent(ch: char) -> i32 {
    if matches!(ch, 'g' | 'p' | 'q' | 'y' | 'μ') {
        2
    } else {
        0
    }
}

fn glyph(ch: char) -> [u8; 7] {
    let rows = match ch {
        ' ' => [
            ".....", ".....", ".....", ".....", ".....", ".....", ".....",
        ],
        '0' => [
            ".###.", "#...#", "#..##", "#.#.#", "##..#", "#...#", ".###.",
        ],
        '1' => [
            "..#..", ".##..", "..#..", "..#..", "..#..", "..#..", ".###.",
        ],
        '2' => [
            ".###.", "#...#", "....#", "...#.", "..#..", ".#...", "#####",
        ],
        '3' => [
            "#####", "...#.", "..#..", "...#.", "....#", "#...#", ".###.",
        ],
        '4' => [
            "...#.", "..##.", ".#.#.", "#..#.", "#####", "...#.", "...#.",
        ],
        '5' => [
            "#####", "#....", "####.", "....#", "....#", "#...#", ".###.",
        ],
        '6' => [
            "..##.", ".#...", "#....", "####.", "#...#", "#...#", ".###.",
        ],
        '7' => [
            "#####", "....#", "...#.", "..#..", ".#...", ".#...", ".#...",
        ],
        '8' => [
            ".###.", "#...#", "#...#", ".###.", "#...#", "#...#", ".###.",
        ],
        '9' => [
            ".###.", "#...#", "#...#", ".####", "....#", "...#.", ".##..",
        ],
        'A' => [
            ".###.", "#...#", "#...#", "#####", "#...#", "#...#", "#...#",
        ],
        'B' => [
            "####.", "#...#", "#...#", "####.", "#...#", "#...#", "####.",
        ],
        'C' => [
            ".###.", "#...#", "#....", "#....", "#....", "#...#", ".###.",
        ],
        'D' => [
            "###..", "#..#.", "#...#", "#...#", "#...#", "#..#.", "###..",
        ],
        'E' => [
            "#####", "#....", "#....", "####.", "#....", "#....", "#####",
        ],
        'F' => [
            "#####", "#....", "#....", "####.", "#....", "#....", "#....",
        ],
        'G' => [
            ".###.", "#...#", "#....", "#.###", "#...#", "#...#", ".####",
        ],
        'H' => [
            "#...#", "#...#", "#...#", "#####", "#...#", "#...#", "#...#",
        ],
        'I' => [
            ".###.", "..#..", "..#..", "..#..", "..#..", "..#..", ".###.",
        ],
        'J' => [
            "..###", "...#.", "...#.", "...#.", "...#.", "#..#.", ".##..",
        ],
        'K' => [
            "#...#", "#..#.", "#.#..", "##...", "#.#..", "#..#.", "#...#",
        ],
        'L' => [
            "#....", "#....", "#....", "#....", "#....", "#....", "#####",
        ],
        'M' => [
            "#...#", "##.##", "#.#.#", "#.#.#", "#...#", "#...#", "#...#",
        ],
        'N' => [
            "#...#", "#...#", "##..#", "#.#.#", "#..##", "#...#", "#...#",
        ],
        'O' => [
            ".###.", "#...#", "#...#", "#...#", "#...#", "#...#", ".###.",
        ],
        'P' => [
            "####.", "#...#", "#...#", "####.", "#....", "#....", "#....",
        ],
        'Q' => [
            ".###.", "#...#", "#...#", "#...#", "#.#.#", "#..#.", ".##.#",
        ],
        'R' => [
            "####.", "#...#", "#...#", "####.", "#.#..", "#..#.", "#...#",
        ],
        'S' => [
            ".####", "#....", "#....", ".###.", "....#", "....#", "####.",
        ],
        'T' => [
            "#####", "..#..", "..#..", "..#..", "..#..", "..#..", "..#..",
        ],
        'U' => [
            "#...#", "#...#", "#...#", "#...#", "#...#", "#...#", ".###.",
        ],
        'V' => [
            "#...#", "#...#", "#...#", "#...#", "#...#", ".#.#.", "..#..",
        ],
        'W' => [
            "#...#", "#...#", "#...#", "#.#.#", "#.#.#", "#.#.#", ".#.#.",
        ],
        'X' => [
            "#...#", "#...#", ".#.#.", "..#..", ".#.#.", "#...#", "#...#",
        ],
        'Y' => [
            "#...#", "#...#", ".#.#.", "..#..", "..#..", "..#..", "..#..",
        ],
        'Z' => [
            "#####", "....#", "...#.", "..#..", ".#...", "#....", "#####",
        ],
        'a' => [
            ".....", ".....", ".###.", "....#", ".####", "#...#", ".####",
        ],
        'b' => [
            "#....", "#....", "#.##.", "##..#", "#...#", "#...#", "####.",
        ],
        'c' => [
            ".....", ".....", ".###.", "#....", "#....", "#...#", ".###.",
        ],
        'd' => [
            "....#", "....#", ".##.#", "#..##", "#...#", "#...#", ".####",
        ],
        'e' => [
            ".....", ".....", ".###.", "#...#", "#####", "#....", ".###.",
        ],
        'f' => [
            "..##.", ".#..#", ".#...", "###..", ".#...", ".#...", ".#...",
        ],
        'g' => [
            ".####", "#...#", "#...#", "#...#", ".####", "....#", ".###.",
        ],
        'h' => [
            "#....", "#....", "#.##.", "##..#", "#...#", "#...#", "#...#",
        ],
        'i' => [
            "..#..", ".....", ".##..", "..#..", "..#..", "..#..", ".###.",
        ],
        'j' => [
            "...#.", ".....", "..##.", "...#.", "...#.", "#..#.", ".##..",
        ],
        'k' => [
            "#....", "#....", "#..#.", "#.#..", "##...", "#.#..", "#..#.",
        ],
        'l' => [
            ".##..", "..#..", "..#..", "..#..", "..#..", "..#..", ".###.",
        ],
        'm' => [
            ".....", ".....", "##.#.", "#.#.#", "#.#.#", "#...#", "#...#",
        ],
        'n' => [
            ".....", ".....", "#.##.", "##..#", "#...#", "#...#", "#...#",
        ],
        'o' => [
            ".....", ".....", ".###.", "#...#", "#...#", "#...#", ".###.",
        ],
        'p' => [
            "####.", "#...#", "#...#", "#...#", "####.", "#....", "#....",
        ],
        'q' => [
            ".####", "#...#", "#...#", "#...#", ".####", "....#", "....#",
        ],
        'r' => [
            ".....", ".....", "#.##.", "##..#", "#....", "#....", "#....",
        ],
        's' => [
            ".....", ".....", ".####", "#....", ".###.", "....#", "####.",
        ],
        't' => [
            ".#...", ".#...", "###..", ".#...", ".#...", ".#..#", "..##.",
        ],
        'u' => [
            ".....", ".....", "#...#", "#...#", "#...#", "#..##", ".##.#",
        ],
        'v' => [
            ".....", ".....", "#...#", "#...#", "#...#", ".#.#.", "..#..",
        ],
        'w' => [
            ".....", ".....", "#...#", "#...#", "#.#.#", "#.#.#", ".#.#.",
        ],
        'x' => [
            ".....", ".....", "#...#", ".#.#.", "..#..", ".#.#.", "#...#",
        ],
        'y' => [
            "#...#", "#...#", "#...#", "#...#", ".####", "....#", ".###.",
        ],
        'z' => [
            ".....", ".....", "#####", "...#.", "..#..", ".#...", "#####",
        ],
        '.' => [
            ".....", ".....", ".....", ".....", ".....", ".##..", ".##..",
        ],
        ',' => [
            ".....", ".....", ".....", ".....", ".##..", "..#..", ".#...",
        ],
        ':' => [
            ".....", ".##..", ".##..", ".....", ".##..", ".##..", ".....",
        ],
        ';' => [
            ".....", ".##..", ".##..", ".....", ".##..", "..#..", ".#...",
        ],
        '-' => [
            ".....", ".....", ".....", ".###.", ".....", ".....", ".....",
        ],
        '−' | '–' | '—' => [
            ".....", ".....", ".....", "#####", ".....", ".....", ".....",
        ],
        '+' => [
            ".....", "..#..", "..#..", "#####", "..#..", "..#..", ".....",
        ],
        '=' => [
            ".....", ".....", "#####", ".....", "#####", ".....", ".....",
        ],
        '(' => [
            "...#.", "..#..", ".#...", ".#...", ".#...", "..#..", "...#.",
        ],
        ')' => [
            ".#...", "..#..", "...#.", "...#.", "...#.", "..#..", ".#...",
        ],
        '[' => [
            ".###.", ".#...", ".#...", ".#...", ".#...", ".#...", ".###.",
        ],
        ']' => [
            ".###.", "...#.", "...#.", "...#.", "...#.", "...#.", ".###.",
        ],
        '/' => [
            ".....", "....#", "...#.", "..#..", ".#...", "#....", ".....",
        ],
        '%' => [
            "##...", "##..#", "...#.", "..#..", ".#...", "#..##", "...##",
        ],
        '_' => [
            ".....", ".....", ".....", ".....", ".....", ".....", "#####",
        ],
        '\'' => [
            "..#..", "..#..", ".#...", ".....", ".....", ".....", ".....",
        ],
        '"' => [
            ".#.#.", ".#.#.", ".....", ".....", ".....", ".....", ".....",
        ],
        '!' => [
            "..#..", "..#..", "..#..", "..#..", "..#..", ".....", "..#..",
        ],
        '?' => [
            ".###.", "#...#", "....#", "...#.", "..#..", ".....", "..#..",
        ],
        '<' => [
            "...#.", "..#..", ".#...", "#....", ".#...", "..#..", "...#.",
        ],
        '>' => [
            ".#...", "..#..", "...#.", "....#", "...#.", "..#..", ".#...",
        ],
        '*' => [
            ".....", "..#..", "#.#.#", ".###.", "#.#.#", "..#..", ".....",
        ],
        '#' => [
            ".#.#.", ".#.#.", "#####", ".#.#.", "#####", ".#.#.", ".#.#.",
        ],
        '|' => [
            "..#..", "..#..", "..#..", "..#..", "..#..", "..#..", "..#..",
        ],
        '~' => [
            ".....", ".....", ".#...", "#.#.#", "...#.", ".....", ".....",
        ],
        'ε' => [
            ".....", ".....", ".###.", "#....", ".##..", "#....", ".###.",
        ],
        'α' => [
            ".....", ".....", ".##.#", "#..#.", "#..#.", "#..#.", ".##.#",
        ],
        'β' => [
            ".##..", "#..#.", "#.#..", "#..#.", "#...#", "##..#", "#.##.",
        ],
        'γ' => [
            ".....", ".....", "#...#", ".#.#.", "..#..", "..#..", "..#..",
        ],
        'σ' => [
            ".....", ".....", ".####", "#..#.", "#...#", "#...#", ".###.",
        ],
        'τ' => [
            ".....", ".....", "#####", "..#..", "..#..", "..#..", "...##",
        ],
        'μ' => [
            "#...#", "#...#", "#...#", "#...#", "##.##", "#.#.#", "#....",
        ],
        'κ' => [
            ".....", ".....", "#..#.", "#.#..", "##...", "#.#..", "#..#.",
        ],
        'π' => [
            ".....", ".....", "#####", ".#.#.", ".#.#.", ".#.#.", ".#..#",
        ],
        'Δ' => [
            ".....", "..#..", "..#..", ".#.#.", ".#.#.", "#...#", "#####",
        ],
        'Σ' => [
            "#####", "#....", ".#...", "..#..", ".#...", "#....", "#####",
        ],
        '√' => [
            "...##", "...#.", "...#.", "..#..", "#.#..", ".#...", ".#...",
        ],
        '→' => [
            ".....", "..#..", "...#.", "#####", "...#.", "..#..", ".....",
        ],
        '×' => [
            ".....", ".....", "#...#", ".#.#.", "..#..", ".#.#.", "#...#",
        ],
        '·' => [
            ".....", ".....", ".....", "..#..", ".....", ".....", ".....",
        ],
        '≈' => [
            ".....", ".#...", "#.#.#", "...#.", ".#...", "#.#.#", "...#.",
        ],
        '≤' => [
            "...##", ".##..", "#....", ".##..", "...##", ".....", "#####",
        ],
        '≥' => [
            "##...", "..##.", "....#", "..##.", "##...", ".....", "#####",
        ],
        '∞' => [
            ".....", ".....", ".#.#.", "#.#.#", "#.#.#", ".#.#.", ".....",
        ],
        _ => [
            "#####", "#...#", "#...#", "#...#", "#...#", "#...#", "#####",
        ],
    };
    let mut out = [0u8; 7];
    for (o, row) in out.iter_mut().zip(rows) {
        *o = row
            .bytes()
            .fold(0u8, |acc, b| (acc << 1) | u8::from(b == b'#'));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nice_steps() {
        assert_eq!(nice_step(10.0, 5.0), 2.0);
        assert_eq!(nice_step(1.0, 5.0), 0.2);
        assert_eq!(nice_step(7000.0, 6.0), 1000.0);
        assert_eq!(tick_label(0.30000000000000004, 0.1), "0.3");
        assert_eq!(tick_label(2000.0, 1000.0), "2000");
        assert_eq!(tick_label(3e7, 1e7), "3e7");
    }

    #[test]
    fn log_ticks_cover_decades() {
        let t = log_ticks(1.0, 10_000.0);
        let labels: Vec<&str> = t.major.iter().map(|(_, l)| l.as_str()).collect();
        assert_eq!(labels, ["1", "10", "100", "1000", "10000"]);
        assert_eq!(t.minor.len(), 4 * 8);
    }

    #[test]
    fn every_glyph_row_is_five_wide() {
        // A glyph's rows fold into 5 bits; the unknown-char box is distinct from letters.
        for ch in "AZaz09%ε√→".chars() {
            assert!(glyph(ch).iter().all(|&r| r < 32));
            assert_ne!(glyph(ch), glyph('\u{1F600}'), "{ch}");
        }
    }

    #[test]
    fn writes_a_png() {
        let dir = std::env::temp_dir().join(format!("maxent-plot-test-{}", std::process::id()));
        let path = dir.join("sub/plot.png");
        let series = [
            Series {
                label: "sin".into(),
                points: (0..200)
                    .map(|i| (i as f64, (i as f64 / 20.0).sin()))
                    .collect(),
            },
            Series {
                label: "gap".into(),
                points: vec![(0.0, 0.0), (f64::NAN, 1.0), (100.0, 0.5)],
            },
        ];
        line_plot(&path, "Test", "x", "y", &series).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        let opts = PlotOptions {
            log_x: true,
            dashed: vec![1],
            ..PlotOptions::default()
        };
        line_plot_with(&path, "Log", "t", "R", &series, &opts).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
