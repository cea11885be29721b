//! PNG plots for every process: line plots (several labelled series, each optionally with a
//! shaded band or error bars, dashed or with point markers, linear or log-10 x axis) and
//! heatmaps (a grid of cells on a diverging or sequential colour scale, with a colour bar and
//! the value printed in each cell). Drawn with the `plotters` crate's bitmap backend and
//! encoded with the `png` crate.
//!
//! # Fonts
//!
//! Text is rasterised by `ab_glyph` (pure Rust) from DejaVu Sans, which the `dejavu` crate
//! embeds in the binary (DejaVu's licence: Bitstream Vera, permissive). Nothing is looked up
//! on the system: no fontconfig, no freetype, no font files, so plots work in a `FROM scratch`
//! container. plotters' `ttf`/`font-kit` features (which load system fonts) are off.
//!
//! # Line plots
//!
//! ```no_run
//! use maxent_learner::plot::{line_plot_with, plus_minus, PlotOptions, Series};
//! # fn main() -> Result<(), maxent_learner::plot::PlotError> {
//! let mean: Vec<(f64, f64)> = (1..=100).map(|t| (t as f64, (t as f64).ln())).collect();
//! let sd = vec![0.3; mean.len()];
//! let series = vec![
//!     // A line with a shaded ±1 sd band.
//!     Series::new("UCB1", mean.clone()).band(plus_minus(&mean, &sd)),
//!     // A dashed reference curve.
//!     Series::new("bound", (1..=100).map(|t| (t as f64, 2.0 * (t as f64).ln())).collect())
//!         .dashed(),
//!     // Points with error bars, joined by a line.
//!     Series::new("eval", vec![(10.0, 2.0), (50.0, 3.5), (100.0, 4.4)])
//!         .line_markers()
//!         .error_bars(vec![(1.5, 2.5), (3.0, 4.0), (4.0, 4.8)]),
//! ];
//! line_plot_with(
//!     "out/regret.png".as_ref(),
//!     "Bernoulli bandit: regret",
//!     "t (log scale)",
//!     "Regret R(t)",
//!     &series,
//!     &PlotOptions { log_x: true, x_range: Some((1.0, 100.0)), ..PlotOptions::default() },
//! )
//! # }
//! ```
//!
//! Series take colours from [`PALETTE`] in order. Non-finite points (and, on a log x axis,
//! points with x ≤ 0) break a line; lines that leave a fixed `y_range` are clipped at the frame
//! (they do not run along it). The y range is rounded out to whole ticks. The legend (series
//! with an empty label are left out of it) goes into the corner of the plot where it hides the
//! fewest drawn pixels.
//!
//! # Heatmaps
//!
//! ```no_run
//! use maxent_learner::plot::{ColourScale, Heatmap};
//! # fn main() -> Result<(), maxent_learner::plot::PlotError> {
//! let z: Vec<f64> = (0..25).map(|i| (i as f64 - 12.0) / 6.0).collect();
//! let mut map = Heatmap::new("true reward (z-score)", 5, 5, z);
//! map.scale = ColourScale::Diverging { limit: 2.0 }; // shared with a second map
//! map.colour_bar_label = "z-score".into();
//! map.write("out/irl_true_reward.png".as_ref())
//! # }
//! ```
//!
//! Row 0 of the row-major values is drawn at the top; rows and columns are numbered from 0 on
//! the axes. A cell's number is printed (with [`Heatmap::decimals`] decimals) when the cell is
//! wide enough for it. [`Heatmap::image_size`] tells the size of the PNG before it is drawn.
//!
//! # Switching from `cli/src/plot.rs`
//!
//! - `Series { label, points }` is `Series::new(label, points)`; the old
//!   `PlotOptions { dashed: vec![i], .. }` is `.dashed()` on series `i`. `width`, `height`,
//!   `log_x`, `x_range` and `y_range` mean what they meant, with the same defaults.
//! - [`line_plot`] and [`line_plot_with`] keep their arguments; they return [`PlotError`]
//!   (a `std::error::Error`, so `?` into `anyhow` works).
//! - The IRL maps: `Heatmap { scale: ColourScale::Diverging { limit: scale }, ..Heatmap::new(
//!   title, size, size, values) }.write(path)` replaces `heatmap(path, size, values, scale)` with
//!   the same blue–white–red colours; the image now has a title, axes and a colour bar, so
//!   it is larger than the old `size·50 + 2` pixels square ([`Heatmap::image_size`]).
//! - The learning curve is [`crate::curve::LearningCurve`]; its `push_eval` takes the
//!   evaluation's std too.
//!
//! # What it costs (measured on the shared 2-core dev machine, release profile)
//!
//! - Build: the crates this adds (plotters, plotters-backend, plotters-bitmap, ab_glyph,
//!   ab_glyph_rasterizer, owned_ttf_parser, ttf-parser, dejavu; num-traits, once_cell and libm
//!   were already in the tree) build cold in 28 s of wall time and 12.5 s of CPU
//!   (`cargo build --release -p plotters -p dejavu` into an empty target directory, load
//!   average about 8); ttf-parser is most of it.
//! - Binary size: the learner's test binary grows from 10.73 MB to 12.20 MB (+1.47 MB;
//!   stripped 8.12 → 9.50 MB, +1.38 MB). Of that, 0.76 MB is the embedded DejaVu Sans
//!   Regular (`.rodata` +0.81 MB) and 0.48 MB code (`.text`). No shared library is added
//!   (`ldd`: libgcc_s, libm, libc, as before).
//! - Time: a 1000×640 learning curve renders and encodes in well under 0.1 s.
//! - Files (PNG, best compression): a 1000×640 learning curve or bandit plot is 35–47 KB, a
//!   480×320 plot about 10 KB, a 5×5 heatmap 33 KB, an 8×12 one 45 KB.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

/// The colour type of [`Series::colour`], [`PALETTE`] and [`ColourScale::colour`].
pub use plotters::style::RGBColor;

/// Why a plot could not be made.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The data or the options do not describe a plot (lengths disagree, size too small, …).
    #[error("invalid plot: {0}")]
    Invalid(String),
    /// plotters failed while drawing.
    #[error("drawing the plot: {0}")]
    Draw(String),
    /// Creating the directory or the file failed.
    #[error("writing {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// PNG encoding failed.
    #[error("encoding PNG {path}: {source}")]
    Png {
        path: PathBuf,
        source: png::EncodingError,
    },
}

fn draw_err<E: std::fmt::Display>(e: E) -> PlotError {
    PlotError::Draw(e.to_string())
}

/// The font family every plot uses (DejaVu Sans, registered on first use).
const FONT: &str = "sans-serif";

/// Registers the embedded font with plotters once per process.
fn fonts() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular()).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(PlotError::Draw("the embedded font did not load".into()))
    }
}

// ---------------------------------------------------------------------------------------------
// Images.

/// An RGB image in memory (3 bytes per pixel, rows top to bottom).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    /// `width * height * 3` bytes.
    pub rgb: Vec<u8>,
}

impl Image {
    /// The image as an 8-bit RGB PNG file's bytes.
    pub fn to_png(&self) -> Result<Vec<u8>, png::EncodingError> {
        let mut bytes = Vec::new();
        let mut enc = png::Encoder::new(&mut bytes, self.width, self.height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Best);
        let mut writer = enc.write_header()?;
        writer.write_image_data(&self.rgb)?;
        writer.finish()?;
        Ok(bytes)
    }

    /// Writes the image as a PNG file (parent directories are created). The file is replaced
    /// atomically (written beside it, then renamed), so a reader never sees half a plot.
    pub fn write_png(&self, path: &Path) -> Result<(), PlotError> {
        let bytes = self.to_png().map_err(|source| PlotError::Png {
            path: path.to_path_buf(),
            source,
        })?;
        let io = |source| PlotError::Io {
            path: path.to_path_buf(),
            source,
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(".tmp");
        let tmp = PathBuf::from(tmp);
        std::fs::write(&tmp, &bytes).map_err(io)?;
        std::fs::rename(&tmp, path).map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            io(e)
        })
    }
}

/// Runs `draw` on the `width × height` RGB pixels `rgb` through plotters' bitmap backend.
fn with_canvas(
    width: u32,
    height: u32,
    rgb: &mut [u8],
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>) -> Result<(), PlotError>,
) -> Result<(), PlotError> {
    let root = BitMapBackend::with_buffer(rgb, (width, height)).into_drawing_area();
    draw(&root)?;
    root.present().map_err(draw_err)
}

// ---------------------------------------------------------------------------------------------
// Line plots.

/// Series colours, in order (matplotlib's `tab10`): distinct from each other on white.
pub const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

const GRID: RGBColor = RGBColor(222, 222, 222);
const GRID_MINOR: RGBColor = RGBColor(240, 240, 240);
const LEGEND_BORDER: RGBColor = RGBColor(170, 170, 170);

/// How a series' points are drawn.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Style {
    /// A solid line through the points.
    #[default]
    Line,
    /// A dashed line (e.g. a theoretical bound).
    Dashed,
    /// A filled circle at each point, no line.
    Markers,
    /// A solid line with a filled circle at each point.
    LineMarkers,
}

/// The spread drawn around a series: one `(low, high)` y pair per point of the series.
#[derive(Clone, Debug, PartialEq)]
pub enum Spread {
    /// A shaded band between the lows and the highs, in the series' colour.
    Band(Vec<(f64, f64)>),
    /// A vertical bar with caps from low to high at each point.
    ErrorBars(Vec<(f64, f64)>),
}

impl Spread {
    fn bounds(&self) -> &[(f64, f64)] {
        match self {
            Spread::Band(b) | Spread::ErrorBars(b) => b,
        }
    }
}

/// One series of a line plot: its legend label, its (x, y) points in drawing order, how they
/// are drawn, and an optional spread.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Series {
    /// The legend text (an empty label keeps the series out of the legend).
    pub label: String,
    /// The points, in drawing order.
    pub points: Vec<(f64, f64)>,
    /// Line, dashed line, markers, or line with markers.
    pub style: Style,
    /// A band or error bars, with one `(low, high)` per point.
    pub spread: Option<Spread>,
    /// The colour; `None`: [`PALETTE`] at the series' index.
    pub colour: Option<RGBColor>,
}

impl Series {
    /// A solid line through `points`.
    pub fn new(label: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self {
            label: label.into(),
            points,
            style: Style::Line,
            spread: None,
            colour: None,
        }
    }

    /// Draws the series in `colour` instead of the palette's.
    pub fn colour(mut self, colour: RGBColor) -> Self {
        self.colour = Some(colour);
        self
    }

    /// The colour of the series at index `i` of a plot.
    fn colour_at(&self, i: usize) -> RGBColor {
        self.colour.unwrap_or(PALETTE[i % PALETTE.len()])
    }

    /// Draws the series dashed.
    pub fn dashed(mut self) -> Self {
        self.style = Style::Dashed;
        self
    }

    /// Draws a marker at each point and no line.
    pub fn markers(mut self) -> Self {
        self.style = Style::Markers;
        self
    }

    /// Draws a line and a marker at each point.
    pub fn line_markers(mut self) -> Self {
        self.style = Style::LineMarkers;
        self
    }

    /// Shades the band between `bounds` (one `(low, high)` per point).
    pub fn band(mut self, bounds: Vec<(f64, f64)>) -> Self {
        self.spread = Some(Spread::Band(bounds));
        self
    }

    /// Draws error bars from low to high (one `(low, high)` per point).
    pub fn error_bars(mut self, bounds: Vec<(f64, f64)>) -> Self {
        self.spread = Some(Spread::ErrorBars(bounds));
        self
    }
}

/// `(y − h, y + h)` for each point and half-width `h`: the bounds of a ±h spread (e.g. ±1
/// standard deviation) for [`Series::band`] or [`Series::error_bars`]. Extra points or widths
/// are dropped.
pub fn plus_minus(points: &[(f64, f64)], half_widths: &[f64]) -> Vec<(f64, f64)> {
    points
        .iter()
        .zip(half_widths)
        .map(|(&(_, y), &h)| (y - h, y + h))
        .collect()
}

/// Size and axes of a line plot.
#[derive(Clone, Debug, PartialEq)]
pub struct PlotOptions {
    /// Image width in pixels (300 to 10000).
    pub width: u32,
    /// Image height in pixels (200 to 10000).
    pub height: u32,
    /// Logarithmic (base-10) x axis: decades labelled, light grid lines at 2..9.
    pub log_x: bool,
    /// Fixed x range instead of the data's (positive for a log axis).
    pub x_range: Option<(f64, f64)>,
    /// Fixed y range instead of the data's (rounded out to whole ticks; lines leaving it are
    /// clipped).
    pub y_range: Option<(f64, f64)>,
}

impl Default for PlotOptions {
    fn default() -> Self {
        Self {
            width: 1000,
            height: 640,
            log_x: false,
            x_range: None,
            y_range: None,
        }
    }
}

/// Writes a line plot of `series` with default [`PlotOptions`] (1000×640, linear axes, data
/// ranges) to the PNG file `path`; parent directories are created.
pub fn line_plot(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> Result<(), PlotError> {
    line_plot_with(
        path,
        title,
        x_label,
        y_label,
        series,
        &PlotOptions::default(),
    )
}

/// [`line_plot`] with size and axis options.
pub fn line_plot_with(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    opts: &PlotOptions,
) -> Result<(), PlotError> {
    render_line_plot(title, x_label, y_label, series, opts)?.write_png(path)
}

/// Draws a line plot in memory (what [`line_plot_with`] writes).
pub fn render_line_plot(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    opts: &PlotOptions,
) -> Result<Image, PlotError> {
    validate(series, opts)?;
    fonts()?;
    let axes = Axes::new(series, opts)?;
    let (w, h) = (opts.width, opts.height);
    let k = text_scale(w, h);
    let mut rgb = vec![255u8; w as usize * h as usize * 3];
    let mut plot_px = (0..0, 0..0);
    with_canvas(w, h, &mut rgb, |root| {
        plot_px = draw_chart(root, title, x_label, y_label, series, &axes, k)?;
        Ok(())
    })?;
    let legend = Legend::measure(series, k)?;
    if let Some(legend) = legend {
        let corner = legend.best_corner(&rgb, w, &plot_px);
        with_canvas(w, h, &mut rgb, |root| legend.draw(root, corner))?;
    }
    Ok(Image {
        width: w,
        height: h,
        rgb,
    })
}

fn validate(series: &[Series], opts: &PlotOptions) -> Result<(), PlotError> {
    if opts.width < 300 || opts.height < 200 || opts.width > 10_000 || opts.height > 10_000 {
        return Err(PlotError::Invalid(format!(
            "plot size {}x{} is outside 300x200 to 10000x10000",
            opts.width, opts.height
        )));
    }
    for s in series {
        if let Some(spread) = &s.spread {
            if spread.bounds().len() != s.points.len() {
                return Err(PlotError::Invalid(format!(
                    "series {:?}: {} spread bounds for {} points",
                    s.label,
                    spread.bounds().len(),
                    s.points.len()
                )));
            }
        }
    }
    for (name, r) in [("x_range", opts.x_range), ("y_range", opts.y_range)] {
        if let Some((lo, hi)) = r {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(PlotError::Invalid(format!("{name} {lo}..{hi} is empty")));
            }
        }
    }
    if let (true, Some((lo, _))) = (opts.log_x, opts.x_range) {
        if lo <= 0.0 {
            return Err(PlotError::Invalid(format!(
                "a log x axis needs a positive x_range, got {lo}"
            )));
        }
    }
    Ok(())
}

/// Font sizes grow with the image (1.0 at 1000×640).
fn text_scale(w: u32, h: u32) -> f64 {
    (f64::from(w) / 1000.0)
        .min(f64::from(h) / 640.0)
        .clamp(0.75, 3.0)
}

fn font(size: f64) -> TextStyle<'static> {
    (FONT, size).into_font().color(&BLACK)
}

/// The axes of a line plot: ranges in plot coordinates (log10 x on a log axis) and ticks.
struct Axes {
    log_x: bool,
    x: (f64, f64),
    y: (f64, f64),
    x_major: Vec<f64>,
    x_minor: Vec<f64>,
    y_major: Vec<f64>,
    x_unit: TickUnit,
    y_unit: TickUnit,
}

/// How tick numbers on one axis are written.
#[derive(Clone, Copy, Debug, PartialEq)]
struct TickUnit {
    /// Divide by this and append `suffix` (1, 1e3 "k", 1e6 "M").
    div: f64,
    suffix: &'static str,
    decimals: usize,
}

impl TickUnit {
    /// The unit for ticks `step` apart with the largest magnitude `max_abs`.
    fn for_ticks(step: f64, max_abs: f64) -> Self {
        let (div, suffix) = if max_abs >= 1e6 && step >= 1e5 {
            (1e6, "M")
        } else if max_abs >= 1e4 && step >= 1e3 {
            (1e3, "k")
        } else {
            (1.0, "")
        };
        // The fewest decimals that write every multiple of the step exactly.
        let s = step / div;
        let decimals = (0..6)
            .find(|&d| {
                let scaled = s * 10f64.powi(d);
                (scaled - scaled.round()).abs() < 1e-6 * scaled.max(1.0)
            })
            .unwrap_or(6) as usize;
        Self {
            div,
            suffix,
            decimals,
        }
    }

    fn format(&self, v: f64) -> String {
        let v = v / self.div;
        if v.abs() < 0.5 * 10f64.powi(-(self.decimals as i32)) {
            // No "-0", and "0" rather than "0k".
            return if self.suffix.is_empty() {
                format!("{:.*}", self.decimals, 0.0)
            } else {
                "0".into()
            };
        }
        // A typographic minus sign (U+2212), as wide as the digits.
        format!("{v:.*}{}", self.decimals, self.suffix).replace('-', "\u{2212}")
    }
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

/// The multiples of `step` in `[lo, hi]`.
fn ticks_in(lo: f64, hi: f64, step: f64) -> Vec<f64> {
    let mut k = (lo / step - 1e-9).ceil();
    let mut out = Vec::new();
    while k * step <= hi + step * 1e-9 {
        out.push(k * step);
        k += 1.0;
    }
    out
}

fn usable(p: (f64, f64), log_x: bool) -> bool {
    p.0.is_finite() && p.1.is_finite() && (!log_x || p.0 > 0.0)
}

/// Widens a degenerate range so that it has positive width.
fn widen(lo: f64, hi: f64) -> (f64, f64) {
    if hi > lo {
        (lo, hi)
    } else {
        let d = if lo == 0.0 { 1.0 } else { lo.abs() * 0.1 };
        (lo - d, hi + d)
    }
}

impl Axes {
    fn new(series: &[Series], opts: &PlotOptions) -> Result<Self, PlotError> {
        let log_x = opts.log_x;
        let mut xs = (f64::INFINITY, f64::NEG_INFINITY);
        let mut ys = (f64::INFINITY, f64::NEG_INFINITY);
        for s in series {
            for (i, &p) in s.points.iter().enumerate() {
                if !usable(p, log_x) {
                    continue;
                }
                xs = (xs.0.min(p.0), xs.1.max(p.0));
                ys = (ys.0.min(p.1), ys.1.max(p.1));
                if let Some(spread) = &s.spread {
                    let (lo, hi) = spread.bounds()[i];
                    for v in [lo, hi].into_iter().filter(|v| v.is_finite()) {
                        ys = (ys.0.min(v), ys.1.max(v));
                    }
                }
            }
        }
        let have_data = xs.0 <= xs.1;
        let (mut x0, mut x1) = opts.x_range.unwrap_or(if have_data {
            xs
        } else if log_x {
            (1.0, 10.0)
        } else {
            (0.0, 1.0)
        });
        if log_x {
            (x0, x1) = (x0.log10(), x1.log10());
        }
        let (x0, x1) = widen(x0, x1);
        let (y0, y1) = match opts.y_range {
            Some(r) => r,
            None if have_data => {
                // A little room so that markers and caps at the extremes are not cut.
                let (lo, hi) = widen(ys.0, ys.1);
                let pad = 0.02 * (hi - lo);
                (lo - pad, hi + pad)
            }
            None => (0.0, 1.0),
        };
        let (y0, y1) = widen(y0, y1);
        let y_step = nice_step(y1 - y0, 6.0);
        let (y0, y1) = (
            (y0 / y_step + 1e-9).floor() * y_step,
            (y1 / y_step - 1e-9).ceil() * y_step,
        );
        let y_major = ticks_in(y0, y1, y_step);
        let y_unit = TickUnit::for_ticks(y_step, y0.abs().max(y1.abs()));
        let (x_major, x_minor, x_unit) = if log_x {
            let (major, minor) = log_ticks(x0, x1);
            (major, minor, TickUnit::for_ticks(1.0, 1.0))
        } else {
            let step = nice_step(x1 - x0, 8.0);
            (
                ticks_in(x0, x1, step),
                Vec::new(),
                TickUnit::for_ticks(step, x0.abs().max(x1.abs())),
            )
        };
        if ![x0, x1, y0, y1].iter().all(|v| v.is_finite()) {
            return Err(PlotError::Invalid("the data span no finite range".into()));
        }
        Ok(Self {
            log_x,
            x: (x0, x1),
            y: (y0, y1),
            x_major,
            x_minor,
            y_major,
            x_unit,
            y_unit,
        })
    }

    /// An x data value in plot coordinates.
    fn px(&self, x: f64) -> f64 {
        if self.log_x {
            x.log10()
        } else {
            x
        }
    }

    fn x_label(&self, v: f64) -> String {
        if self.log_x {
            let x = 10f64.powf(v);
            if (1e-3..1e6).contains(&x) {
                // 1 2 5 10 … 100000 and 0.01, printed without float noise.
                let decimals = if x < 1.0 {
                    (-(x.log10()) - 1e-9).ceil() as usize
                } else {
                    0
                };
                format!("{x:.decimals$}")
            } else {
                let e = v.round() as i32;
                let m = x / 10f64.powi(e);
                if (m - 1.0).abs() < 1e-6 {
                    format!("1e{e}")
                } else {
                    format!("{m:.0}e{e}")
                }
            }
        } else {
            self.x_unit.format(v)
        }
    }
}

/// Ticks of a log axis over `[lo, hi]` (in log10 units): decades as major ticks and the 2..9
/// multiples as minor ones; when fewer than two decades fall inside, 1, 2 and 5 times a power
/// of ten are major instead.
fn log_ticks(lo: f64, hi: f64) -> (Vec<f64>, Vec<f64>) {
    let (e0, e1) = (lo.floor() as i32, hi.ceil() as i32);
    let eps = 1e-9;
    let inside = |v: f64| v >= lo - eps && v <= hi + eps;
    let decades: Vec<f64> = (e0..=e1).map(f64::from).filter(|&v| inside(v)).collect();
    let multiples = |ms: &[u32]| -> Vec<f64> {
        (e0..=e1)
            .flat_map(|e| ms.iter().map(move |&m| f64::from(e) + f64::from(m).log10()))
            .filter(|&v| inside(v))
            .collect()
    };
    if decades.len() >= 2 {
        (decades, multiples(&[2, 3, 4, 5, 6, 7, 8, 9]))
    } else {
        (multiples(&[1, 2, 5]), multiples(&[3, 4, 6, 7, 8, 9]))
    }
}

/// Clips the segment `a`–`b` to the box (Liang–Barsky); `None` when it misses the box.
fn clip_segment(
    a: (f64, f64),
    b: (f64, f64),
    x: (f64, f64),
    y: (f64, f64),
) -> Option<((f64, f64), (f64, f64))> {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [
        (-dx, a.0 - x.0),
        (dx, x.1 - a.0),
        (-dy, a.1 - y.0),
        (dy, y.1 - a.1),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let r = q / p;
            if p < 0.0 {
                t0 = t0.max(r);
            } else {
                t1 = t1.min(r);
            }
        }
    }
    (t0 <= t1).then_some((
        (a.0 + t0 * dx, a.1 + t0 * dy),
        (a.0 + t1 * dx, a.1 + t1 * dy),
    ))
}

/// The visible pieces of a polyline (plot coordinates): broken at unusable points and clipped
/// to the axes' box.
fn visible_runs(points: &[(f64, f64)], axes: &Axes) -> Vec<Vec<(f64, f64)>> {
    let mut runs: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut current: Vec<(f64, f64)> = Vec::new();
    let mut prev: Option<(f64, f64)> = None;
    let close = |current: &mut Vec<(f64, f64)>, runs: &mut Vec<Vec<(f64, f64)>>| {
        if !current.is_empty() {
            runs.push(std::mem::take(current));
        }
    };
    for &p in points {
        if !usable(p, axes.log_x) {
            close(&mut current, &mut runs);
            prev = None;
            continue;
        }
        let q = (axes.px(p.0), p.1);
        match prev {
            None => {
                let inside =
                    q.0 >= axes.x.0 && q.0 <= axes.x.1 && q.1 >= axes.y.0 && q.1 <= axes.y.1;
                if inside {
                    current.push(q);
                }
            }
            Some(a) => match clip_segment(a, q, axes.x, axes.y) {
                Some((s, e)) => {
                    if current.last() != Some(&s) {
                        close(&mut current, &mut runs);
                        current.push(s);
                    }
                    current.push(e);
                    if e != q {
                        close(&mut current, &mut runs);
                    }
                }
                None => close(&mut current, &mut runs),
            },
        }
        prev = Some(q);
    }
    close(&mut current, &mut runs);
    runs
}

/// A linear f64 axis whose grid lines and ticks are given: `major` (labelled, bold grid)
/// and `minor` (light grid).
struct TickedAxis {
    inner: RangedCoordf64,
    major: Vec<f64>,
    minor: Vec<f64>,
}

impl TickedAxis {
    fn new(lo: f64, hi: f64, major: &[f64], minor: &[f64]) -> Self {
        Self {
            inner: (lo..hi).into(),
            major: major.to_vec(),
            minor: minor.to_vec(),
        }
    }
}

impl Ranged for TickedAxis {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        self.inner.map(value, limit)
    }

    fn key_points<Hint: KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        if hint.weight().allow_light_points() {
            self.minor.clone()
        } else {
            self.major.clone()
        }
    }

    fn range(&self) -> std::ops::Range<f64> {
        self.inner.range()
    }
}

type Chart<'a, 'b> = ChartContext<'a, BitMapBackend<'b>, Cartesian2d<TickedAxis, TickedAxis>>;

/// Draws title, axes, grid and series; returns the plotting area's pixel ranges.
fn draw_chart(
    root: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    axes: &Axes,
    k: f64,
) -> Result<(std::ops::Range<i32>, std::ops::Range<i32>), PlotError> {
    root.fill(&WHITE).map_err(draw_err)?;
    let tick_font = font(16.0 * k);
    let desc_font = font(18.0 * k);
    let title_font = font(24.0 * k);
    let y_labels: Vec<String> = axes
        .y_major
        .iter()
        .map(|&v| axes.y_unit.format(v))
        .collect();
    let widest = y_labels
        .iter()
        .map(|l| root.estimate_text_size(l, &tick_font).map(|(w, _)| w))
        .try_fold(0u32, |m, w| w.map(|w| m.max(w)))
        .map_err(draw_err)?;
    let (_, desc_h) = root
        .estimate_text_size("Ag", &desc_font)
        .map_err(draw_err)?;
    let (_, tick_h) = root.estimate_text_size("0", &tick_font).map_err(draw_err)?;
    let y_area = widest + desc_h + (22.0 * k) as u32;
    let x_area = tick_h + desc_h + (24.0 * k) as u32;
    let last_x = axes
        .x_major
        .last()
        .map(|&v| root.estimate_text_size(&axes.x_label(v), &tick_font))
        .transpose()
        .map_err(draw_err)?
        .map_or(0, |(w, _)| w);
    let right = ((last_x / 2) as i32 + 6).max((24.0 * k) as i32);

    let x_spec = TickedAxis::new(axes.x.0, axes.x.1, &axes.x_major, &axes.x_minor);
    let y_spec = TickedAxis::new(axes.y.0, axes.y.1, &axes.y_major, &[]);
    let mut chart: Chart = ChartBuilder::on(root)
        .caption(title, title_font)
        .margin_top((12.0 * k) as i32)
        .margin_left((10.0 * k) as i32)
        .margin_bottom((8.0 * k) as i32)
        .margin_right(right)
        .x_label_area_size(x_area)
        .y_label_area_size(y_area)
        .build_cartesian_2d(x_spec, y_spec)
        .map_err(draw_err)?;
    let x_fmt = |v: &f64| axes.x_label(*v);
    let y_fmt = |v: &f64| axes.y_unit.format(*v);
    chart
        .configure_mesh()
        .bold_line_style(GRID)
        .light_line_style(GRID_MINOR)
        .axis_style(BLACK)
        .label_style(tick_font.clone())
        .axis_desc_style(desc_font.clone())
        .x_desc(x_label)
        .y_desc(y_label)
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .set_all_tick_mark_size((6.0 * k) as i32)
        .draw()
        .map_err(draw_err)?;

    // Bands under everything, then lines and error bars, then markers on top.
    for (i, s) in series.iter().enumerate() {
        if let Some(Spread::Band(bounds)) = &s.spread {
            draw_band(&mut chart, s, bounds, axes, s.colour_at(i))?;
        }
    }
    let stroke = (2.0 * k).round().max(1.0) as u32;
    for (i, s) in series.iter().enumerate() {
        let colour = s.colour_at(i);
        if let Some(Spread::ErrorBars(bounds)) = &s.spread {
            draw_error_bars(&mut chart, s, bounds, axes, colour, k)?;
        }
        let runs = visible_runs(&s.points, axes);
        let style = colour.stroke_width(stroke);
        match s.style {
            Style::Line | Style::LineMarkers => {
                for run in runs {
                    chart
                        .draw_series(LineSeries::new(run, style))
                        .map_err(draw_err)?;
                }
            }
            Style::Dashed => {
                let (dash, gap) = ((9.0 * k) as i32, (6.0 * k) as i32);
                for run in runs {
                    chart
                        .draw_series(DashedLineSeries::new(run, dash, gap, style))
                        .map_err(draw_err)?;
                }
            }
            Style::Markers => {}
        }
    }
    let radius = (4.0 * k).round().max(2.0) as i32;
    for (i, s) in series.iter().enumerate() {
        if matches!(s.style, Style::Markers | Style::LineMarkers) {
            let colour = s.colour_at(i);
            let pts = s
                .points
                .iter()
                .filter(|&&p| usable(p, axes.log_x))
                .map(|&(x, y)| (axes.px(x), y))
                .filter(|&(x, y)| in_box(x, y, axes));
            chart
                .draw_series(pts.map(|p| {
                    EmptyElement::at(p)
                        + Circle::new((0, 0), radius, colour.filled())
                        + Circle::new((0, 0), radius, WHITE.stroke_width(1))
                }))
                .map_err(draw_err)?;
        }
    }
    Ok(chart.plotting_area().get_pixel_range())
}

fn in_box(x: f64, y: f64, axes: &Axes) -> bool {
    x >= axes.x.0 && x <= axes.x.1 && y >= axes.y.0 && y <= axes.y.1
}

/// Shades the band between the bounds over each unbroken run of points (y clamped to the
/// axes).
fn draw_band(
    chart: &mut Chart,
    s: &Series,
    bounds: &[(f64, f64)],
    axes: &Axes,
    colour: RGBColor,
) -> Result<(), PlotError> {
    let clamp_y = |v: f64| v.clamp(axes.y.0, axes.y.1);
    let mut runs: Vec<Vec<(f64, f64, f64)>> = vec![Vec::new()];
    for (&p, &(lo, hi)) in s.points.iter().zip(bounds) {
        if usable(p, axes.log_x) && lo.is_finite() && hi.is_finite() {
            let x = axes.px(p.0).clamp(axes.x.0, axes.x.1);
            runs.last_mut()
                .expect("one run")
                .push((x, clamp_y(lo.min(hi)), clamp_y(lo.max(hi))));
        } else if !runs.last().expect("one run").is_empty() {
            runs.push(Vec::new());
        }
    }
    for run in runs.into_iter().filter(|r| r.len() >= 2) {
        let outline: Vec<(f64, f64)> = run
            .iter()
            .map(|&(x, _, hi)| (x, hi))
            .chain(run.iter().rev().map(|&(x, lo, _)| (x, lo)))
            .collect();
        chart
            .draw_series(std::iter::once(Polygon::new(
                outline,
                colour.mix(0.2).filled(),
            )))
            .map_err(draw_err)?;
    }
    Ok(())
}

/// Vertical bars from low to high with caps (clipped to the axes).
fn draw_error_bars(
    chart: &mut Chart,
    s: &Series,
    bounds: &[(f64, f64)],
    axes: &Axes,
    colour: RGBColor,
    k: f64,
) -> Result<(), PlotError> {
    let style = colour.stroke_width((1.5 * k).round().max(1.0) as u32);
    let cap = (5.0 * k).round() as i32;
    for (&p, &(lo, hi)) in s.points.iter().zip(bounds) {
        if !(usable(p, axes.log_x) && lo.is_finite() && hi.is_finite()) {
            continue;
        }
        let x = axes.px(p.0);
        if x < axes.x.0 || x > axes.x.1 {
            continue;
        }
        let (lo, hi) = (lo.min(hi), lo.max(hi));
        let (clo, chi) = (lo.max(axes.y.0), hi.min(axes.y.1));
        if clo > chi {
            continue;
        }
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(x, clo), (x, chi)],
                style,
            )))
            .map_err(draw_err)?;
        for (v, shown) in [(lo, lo == clo), (hi, hi == chi)] {
            if shown {
                chart
                    .draw_series(std::iter::once(
                        EmptyElement::at((x, v))
                            + PathElement::new(vec![(-cap, 0), (cap, 0)], style),
                    ))
                    .map_err(draw_err)?;
            }
        }
    }
    Ok(())
}

/// The legend box: its size and rows, placed after the series are drawn.
struct Legend {
    rows: Vec<LegendRow>,
    width: i32,
    height: i32,
    row_h: i32,
    pad: i32,
    swatch: i32,
    font: TextStyle<'static>,
    k: f64,
}

/// One legend entry: a swatch drawn like the series, and its label.
struct LegendRow {
    label: String,
    style: Style,
    band: bool,
    bars: bool,
    colour: RGBColor,
}

impl Legend {
    /// `None` when no series has a label.
    fn measure(series: &[Series], k: f64) -> Result<Option<Self>, PlotError> {
        let rows: Vec<_> = series
            .iter()
            .enumerate()
            .filter(|(_, s)| !s.label.is_empty())
            .map(|(i, s)| LegendRow {
                label: s.label.clone(),
                style: s.style,
                band: matches!(s.spread, Some(Spread::Band(_))),
                bars: matches!(s.spread, Some(Spread::ErrorBars(_))),
                colour: s.colour_at(i),
            })
            .collect();
        if rows.is_empty() {
            return Ok(None);
        }
        let font = font(15.0 * k);
        // Text widths from the font itself (what plotters would measure on any area).
        let mut widest = 0u32;
        for row in &rows {
            let (w, _) = font.font.box_size(&row.label).map_err(draw_err)?;
            widest = widest.max(w);
        }
        let row_h = (24.0 * k) as i32;
        let pad = (10.0 * k) as i32;
        let swatch = (34.0 * k) as i32;
        Ok(Some(Self {
            width: pad + swatch + pad + widest as i32 + pad,
            height: pad / 2 + row_h * rows.len() as i32 + pad / 2,
            rows,
            row_h,
            pad,
            swatch,
            font,
            k,
        }))
    }

    /// The top-left corner (of four inside the plot) under which the fewest pixels differ from
    /// the background and the grid.
    fn best_corner(
        &self,
        rgb: &[u8],
        width: u32,
        plot: &(std::ops::Range<i32>, std::ops::Range<i32>),
    ) -> (i32, i32) {
        let m = (12.0 * self.k) as i32;
        let (px, py) = plot;
        let corners = [
            (px.end - self.width - m, py.start + m),
            (px.start + m, py.start + m),
            (px.end - self.width - m, py.end - self.height - m),
            (px.start + m, py.end - self.height - m),
        ];
        let background = [WHITE, GRID, GRID_MINOR].map(|c| [c.0, c.1, c.2]);
        let height = (rgb.len() / 3 / width as usize) as i32;
        let covered = |(bx, by): (i32, i32)| {
            let mut n = 0usize;
            for y in by.max(0)..(by + self.height).min(height) {
                for x in bx.max(0)..(bx + self.width).min(width as i32) {
                    let i = (y as usize * width as usize + x as usize) * 3;
                    if !background.contains(&[rgb[i], rgb[i + 1], rgb[i + 2]]) {
                        n += 1;
                    }
                }
            }
            n
        };
        corners
            .into_iter()
            .min_by_key(|&c| covered(c))
            .unwrap_or(corners[0])
    }

    fn draw(
        &self,
        root: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
        (bx, by): (i32, i32),
    ) -> Result<(), PlotError> {
        let k = self.k;
        root.draw(&Rectangle::new(
            [(bx, by), (bx + self.width, by + self.height)],
            WHITE.mix(0.92).filled(),
        ))
        .map_err(draw_err)?;
        root.draw(&Rectangle::new(
            [(bx, by), (bx + self.width, by + self.height)],
            LEGEND_BORDER,
        ))
        .map_err(draw_err)?;
        let stroke = (2.0 * k).round().max(1.0) as u32;
        for (i, row) in self.rows.iter().enumerate() {
            let colour = row.colour;
            let mid = by + self.pad / 2 + self.row_h * i as i32 + self.row_h / 2;
            let (x0, x1) = (bx + self.pad, bx + self.pad + self.swatch);
            if row.band {
                let h = (7.0 * k) as i32;
                root.draw(&Rectangle::new(
                    [(x0, mid - h), (x1, mid + h)],
                    colour.mix(0.2).filled(),
                ))
                .map_err(draw_err)?;
            }
            if row.bars {
                let (xm, h, cap) = ((x0 + x1) / 2, (8.0 * k) as i32, (5.0 * k) as i32);
                let s = colour.stroke_width((1.5 * k).round().max(1.0) as u32);
                for path in [
                    vec![(xm, mid - h), (xm, mid + h)],
                    vec![(xm - cap, mid - h), (xm + cap, mid - h)],
                    vec![(xm - cap, mid + h), (xm + cap, mid + h)],
                ] {
                    root.draw(&PathElement::new(path, s)).map_err(draw_err)?;
                }
            }
            match row.style {
                Style::Line | Style::LineMarkers => root
                    .draw(&PathElement::new(
                        vec![(x0, mid), (x1, mid)],
                        colour.stroke_width(stroke),
                    ))
                    .map_err(draw_err)?,
                Style::Dashed => {
                    let (dash, gap) = ((8.0 * k) as i32, (5.0 * k) as i32);
                    let mut x = x0;
                    while x < x1 {
                        root.draw(&PathElement::new(
                            vec![(x, mid), ((x + dash).min(x1), mid)],
                            colour.stroke_width(stroke),
                        ))
                        .map_err(draw_err)?;
                        x += dash + gap;
                    }
                }
                Style::Markers => {}
            }
            if matches!(row.style, Style::Markers | Style::LineMarkers) {
                let r = (4.0 * k).round().max(2.0) as i32;
                let c = ((x0 + x1) / 2, mid);
                root.draw(&Circle::new(c, r, colour.filled()))
                    .map_err(draw_err)?;
                root.draw(&Circle::new(c, r, WHITE.stroke_width(1)))
                    .map_err(draw_err)?;
            }
            root.draw(&Text::new(
                row.label.clone(),
                (x1 + self.pad, mid),
                self.font.pos(Pos::new(HPos::Left, VPos::Center)),
            ))
            .map_err(draw_err)?;
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------
// Heatmaps.

/// How heatmap values map to colours.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ColourScale {
    /// Blue (−limit) – white (0) – red (+limit); values beyond ±limit saturate. For signed
    /// data such as z-scores; give two maps the same limit to compare them.
    Diverging { limit: f64 },
    /// Viridis from `min` (dark blue) to `max` (yellow); values outside saturate.
    Sequential { min: f64, max: f64 },
}

impl ColourScale {
    /// The colour of `v` (non-finite values are grey).
    pub fn colour(&self, v: f64) -> RGBColor {
        if !v.is_finite() {
            return RGBColor(160, 160, 160);
        }
        match *self {
            ColourScale::Diverging { limit } => {
                let t = if limit > 0.0 {
                    (v / limit).clamp(-1.0, 1.0)
                } else {
                    0.0
                };
                let k = |x: f64| (255.0 * (1.0 - 0.85 * x)).round() as u8;
                if t >= 0.0 {
                    RGBColor(255, k(t), k(t))
                } else {
                    RGBColor(k(-t), k(-t), 255)
                }
            }
            ColourScale::Sequential { min, max } => {
                let t = if max > min {
                    ((v - min) / (max - min)).clamp(0.0, 1.0)
                } else {
                    0.5
                };
                viridis(t)
            }
        }
    }

    /// The range the colour bar shows.
    fn range(&self) -> (f64, f64) {
        match *self {
            ColourScale::Diverging { limit } => {
                let l = if limit > 0.0 && limit.is_finite() {
                    limit
                } else {
                    1.0
                };
                (-l, l)
            }
            ColourScale::Sequential { min, max } => widen(min, max),
        }
    }
}

/// Matplotlib's viridis at `t` in [0, 1] (piecewise linear between nine samples).
fn viridis(t: f64) -> RGBColor {
    const STOPS: [(u8, u8, u8); 9] = [
        (68, 1, 84),
        (71, 44, 122),
        (59, 81, 139),
        (44, 113, 142),
        (33, 144, 141),
        (39, 173, 129),
        (92, 200, 99),
        (170, 220, 50),
        (253, 231, 37),
    ];
    let x = t.clamp(0.0, 1.0) * (STOPS.len() - 1) as f64;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f64;
    let lerp = |a: u8, b: u8| (f64::from(a) + f * (f64::from(b) - f64::from(a))).round() as u8;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    RGBColor(lerp(a.0, b.0), lerp(a.1, b.1), lerp(a.2, b.2))
}

/// A heatmap: `rows × cols` values, row-major, row 0 drawn on top.
#[derive(Clone, Debug, PartialEq)]
pub struct Heatmap {
    pub title: String,
    pub rows: usize,
    pub cols: usize,
    /// `rows * cols` values, row-major.
    pub values: Vec<f64>,
    pub scale: ColourScale,
    /// Text beside the colour bar (empty: none).
    pub colour_bar_label: String,
    /// Axis texts below the columns and beside the rows (empty: none).
    pub x_label: String,
    pub y_label: String,
    /// Decimals of the number printed in each cell; `None`: no numbers. Numbers are left out
    /// when the cells are too small for them (cells under about 34 px, or a number wider than
    /// its cell).
    pub decimals: Option<usize>,
    /// Side of a cell in pixels (at least 4; the grid at most 8192 pixels across).
    pub cell_px: u32,
}

impl Heatmap {
    /// A heatmap with the defaults: a diverging scale whose limit is the largest |value|,
    /// two-decimal numbers in the cells, axes labelled "column" and "row", and cells sized so
    /// that the grid is about 480 pixels across (16 to 96 pixels a cell).
    pub fn new(title: impl Into<String>, rows: usize, cols: usize, values: Vec<f64>) -> Self {
        let limit = values
            .iter()
            .filter(|v| v.is_finite())
            .fold(0.0f64, |m, v| m.max(v.abs()));
        let side = rows.max(cols).max(1) as u32;
        Self {
            title: title.into(),
            rows,
            cols,
            values,
            scale: ColourScale::Diverging {
                limit: if limit > 0.0 { limit } else { 1.0 },
            },
            colour_bar_label: String::new(),
            x_label: "column".into(),
            y_label: "row".into(),
            decimals: Some(2),
            cell_px: (480 / side).clamp(16, 96),
        }
    }

    fn layout(&self) -> HeatLayout {
        // Clamped so that the arithmetic cannot overflow; `render` refuses such maps anyway.
        let cell = self.cell_px.min(8192) as i32;
        let (rows, cols) = (self.rows.min(8192) as i32, self.cols.min(8192) as i32);
        let left = 20 + if self.y_label.is_empty() { 0 } else { 26 } + 30;
        let top = 58;
        let grid_w = cell * cols;
        let grid_h = cell * rows;
        let bar_x = left + grid_w + 28;
        let bar_w = 22;
        let right = 64
            + if self.colour_bar_label.is_empty() {
                0
            } else {
                30
            };
        let bottom = 34 + if self.x_label.is_empty() { 0 } else { 26 } + 8;
        HeatLayout {
            cell,
            left,
            top,
            grid_w,
            grid_h,
            bar_x,
            bar_w,
            width: (bar_x + bar_w + right).max(320),
            height: top + grid_h.max(160) + bottom,
        }
    }

    /// The size of the PNG in pixels: the grid of cells plus margins for the title, the axes
    /// and the colour bar.
    pub fn image_size(&self) -> (u32, u32) {
        let l = self.layout();
        (l.width as u32, l.height as u32)
    }

    /// Draws the heatmap in memory.
    pub fn render(&self) -> Result<Image, PlotError> {
        let cells = self.rows.checked_mul(self.cols);
        if self.rows == 0 || self.cols == 0 || cells != Some(self.values.len()) {
            return Err(PlotError::Invalid(format!(
                "heatmap of {}x{} cells: got {} values",
                self.rows,
                self.cols,
                self.values.len()
            )));
        }
        let side = self.rows.max(self.cols).checked_mul(self.cell_px as usize);
        if self.cell_px < 4 || side.is_none_or(|s| s > 8192) {
            return Err(PlotError::Invalid(format!(
                "cell size {} px for {}x{} cells",
                self.cell_px, self.rows, self.cols
            )));
        }
        fonts()?;
        let l = self.layout();
        let (w, h) = (l.width as u32, l.height as u32);
        let mut rgb = vec![255u8; w as usize * h as usize * 3];
        with_canvas(w, h, &mut rgb, |root| self.draw(root, &l))?;
        Ok(Image {
            width: w,
            height: h,
            rgb,
        })
    }

    /// Writes the heatmap as a PNG (parent directories are created).
    pub fn write(&self, path: &Path) -> Result<(), PlotError> {
        self.render()?.write_png(path)
    }

    fn draw(
        &self,
        root: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
        l: &HeatLayout,
    ) -> Result<(), PlotError> {
        root.fill(&WHITE).map_err(draw_err)?;
        let centre = Pos::new(HPos::Center, VPos::Center);
        root.draw(&Text::new(
            self.title.clone(),
            (l.width / 2, 26),
            font(22.0).pos(centre),
        ))
        .map_err(draw_err)?;

        // Cells, with their numbers where they fit.
        // Numbers smaller than 9 px would be unreadable: left out.
        let value_size = (f64::from(self.cell_px) * 0.27).min(16.0);
        let decimals = self.decimals.filter(|_| value_size >= 9.0);
        let value_font = font(value_size);
        for r in 0..self.rows {
            for c in 0..self.cols {
                let v = self.values[r * self.cols + c];
                let (x0, y0) = (l.left + c as i32 * l.cell, l.top + r as i32 * l.cell);
                let colour = self.scale.colour(v);
                root.draw(&Rectangle::new(
                    [(x0, y0), (x0 + l.cell, y0 + l.cell)],
                    colour.filled(),
                ))
                .map_err(draw_err)?;
                if let Some(d) = decimals {
                    let text = if v.is_finite() {
                        format!("{v:.d$}").replace('-', "\u{2212}")
                    } else {
                        "–".into()
                    };
                    let (tw, _) = value_font.font.box_size(&text).map_err(draw_err)?;
                    if (tw as i32) < l.cell - 4 {
                        let lum = 0.299 * f64::from(colour.0)
                            + 0.587 * f64::from(colour.1)
                            + 0.114 * f64::from(colour.2);
                        let ink = if lum < 128.0 { WHITE } else { BLACK };
                        root.draw(&Text::new(
                            text,
                            (x0 + l.cell / 2, y0 + l.cell / 2),
                            value_font.color(&ink).pos(centre),
                        ))
                        .map_err(draw_err)?;
                    }
                }
            }
        }
        // Thin grey grid lines between cells, and a frame.
        let line = RGBColor(150, 150, 150);
        for c in 1..self.cols as i32 {
            let x = l.left + c * l.cell;
            root.draw(&PathElement::new(
                vec![(x, l.top), (x, l.top + l.grid_h)],
                line,
            ))
            .map_err(draw_err)?;
        }
        for r in 1..self.rows as i32 {
            let y = l.top + r * l.cell;
            root.draw(&PathElement::new(
                vec![(l.left, y), (l.left + l.grid_w, y)],
                line,
            ))
            .map_err(draw_err)?;
        }
        root.draw(&Rectangle::new(
            [(l.left, l.top), (l.left + l.grid_w, l.top + l.grid_h)],
            BLACK,
        ))
        .map_err(draw_err)?;

        // Row and column numbers (every k-th when the cells are small).
        let tick_font = font(14.0);
        let every = (24 / l.cell).max(1) as usize;
        for c in (0..self.cols).step_by(every) {
            let x = l.left + c as i32 * l.cell + l.cell / 2;
            root.draw(&Text::new(
                c.to_string(),
                (x, l.top + l.grid_h + 6),
                tick_font.pos(Pos::new(HPos::Center, VPos::Top)),
            ))
            .map_err(draw_err)?;
        }
        for r in (0..self.rows).step_by(every) {
            let y = l.top + r as i32 * l.cell + l.cell / 2;
            root.draw(&Text::new(
                r.to_string(),
                (l.left - 6, y),
                tick_font.pos(Pos::new(HPos::Right, VPos::Center)),
            ))
            .map_err(draw_err)?;
        }
        let desc_font = font(16.0);
        if !self.x_label.is_empty() {
            root.draw(&Text::new(
                self.x_label.clone(),
                (l.left + l.grid_w / 2, l.top + l.grid_h + 30),
                desc_font.pos(Pos::new(HPos::Center, VPos::Top)),
            ))
            .map_err(draw_err)?;
        }
        if !self.y_label.is_empty() {
            root.draw(&Text::new(
                self.y_label.clone(),
                (16, l.top + l.grid_h / 2),
                desc_font
                    .transform(FontTransform::Rotate270)
                    .pos(Pos::new(HPos::Center, VPos::Top)),
            ))
            .map_err(draw_err)?;
        }

        // The colour bar: a vertical gradient over the grid's height with nice ticks.
        let (lo, hi) = self.scale.range();
        let bar_h = l.grid_h.max(120);
        let y_of = |v: f64| l.top + ((hi - v) / (hi - lo) * f64::from(bar_h)).round() as i32;
        for py in 0..bar_h {
            let v = hi - (f64::from(py) + 0.5) / f64::from(bar_h) * (hi - lo);
            root.draw(&Rectangle::new(
                [(l.bar_x, l.top + py), (l.bar_x + l.bar_w, l.top + py + 1)],
                self.scale.colour(v).filled(),
            ))
            .map_err(draw_err)?;
        }
        root.draw(&Rectangle::new(
            [(l.bar_x, l.top), (l.bar_x + l.bar_w, l.top + bar_h)],
            BLACK,
        ))
        .map_err(draw_err)?;
        let step = nice_step(hi - lo, 5.0);
        let unit = TickUnit::for_ticks(step, lo.abs().max(hi.abs()));
        for v in ticks_in(lo, hi, step) {
            let y = y_of(v);
            root.draw(&PathElement::new(
                vec![(l.bar_x + l.bar_w, y), (l.bar_x + l.bar_w + 5, y)],
                BLACK,
            ))
            .map_err(draw_err)?;
            root.draw(&Text::new(
                unit.format(v),
                (l.bar_x + l.bar_w + 8, y),
                tick_font.pos(Pos::new(HPos::Left, VPos::Center)),
            ))
            .map_err(draw_err)?;
        }
        if !self.colour_bar_label.is_empty() {
            root.draw(&Text::new(
                self.colour_bar_label.clone(),
                (l.width - 12, l.top + bar_h / 2),
                desc_font
                    .transform(FontTransform::Rotate90)
                    .pos(Pos::new(HPos::Center, VPos::Top)),
            ))
            .map_err(draw_err)?;
        }
        Ok(())
    }
}

struct HeatLayout {
    cell: i32,
    left: i32,
    top: i32,
    grid_w: i32,
    grid_h: i32,
    bar_x: i32,
    bar_w: i32,
    width: i32,
    height: i32,
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A fresh directory under the system temp dir for one test.
    pub(crate) fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!(
            "maxent-plot-{name}-{}-{:?}",
            std::process::id(),
            std::thread::current().id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// Decodes an RGB PNG: (width, height, pixels).
    pub(crate) fn decode(path: &Path) -> (u32, u32, Vec<u8>) {
        let decoder = png::Decoder::new(std::fs::File::open(path).unwrap());
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!(info.color_type, png::ColorType::Rgb);
        buf.truncate(info.buffer_size());
        (info.width, info.height, buf)
    }

    /// How many pixels have exactly this colour.
    pub(crate) fn count(rgb: &[u8], c: RGBColor) -> usize {
        rgb.chunks(3).filter(|p| p == &[c.0, c.1, c.2]).count()
    }

    /// Asserts the image is not blank: many non-white pixels and some dark (text) ones.
    pub(crate) fn assert_drawn(rgb: &[u8]) {
        let n = rgb.len() / 3;
        let non_white = rgb.chunks(3).filter(|p| p != &[255, 255, 255]).count();
        let dark = rgb.chunks(3).filter(|p| p.iter().all(|&v| v < 80)).count();
        assert!(non_white > n / 100, "{non_white} of {n} pixels drawn");
        assert!(dark > 500, "only {dark} dark pixels: no text or axes?");
    }

    fn sample_dir() -> Option<PathBuf> {
        std::env::var_os("MAXENT_PLOT_SAMPLES").map(PathBuf::from)
    }

    /// Copies a test's PNG to `$MAXENT_PLOT_SAMPLES` when that is set (to look at them).
    pub(crate) fn keep_sample(path: &Path) {
        if let Some(dir) = sample_dir() {
            std::fs::create_dir_all(&dir).unwrap();
            std::fs::copy(path, dir.join(path.file_name().unwrap())).unwrap();
        }
    }

    #[test]
    fn line_plot_with_band_dashed_and_error_bars() {
        let dir = temp_dir("lines");
        let path = dir.join("lines.png");
        let xs: Vec<f64> = (0..=200).map(|i| i as f64 * 500.0).collect();
        let mean: Vec<(f64, f64)> = xs
            .iter()
            .map(|&x| (x, -1500.0 + 1350.0 * (1.0 - (-x / 25_000.0).exp())))
            .collect();
        let sd: Vec<f64> = xs
            .iter()
            .map(|&x| 300.0 * (-x / 40_000.0).exp() + 40.0)
            .collect();
        let evals: Vec<(f64, f64)> = (0..=10)
            .map(|i| {
                let x = i as f64 * 10_000.0;
                (x, -1400.0 + 1250.0 * (1.0 - (-x / 20_000.0).exp()))
            })
            .collect();
        let eval_sd: Vec<f64> = evals.iter().map(|_| 120.0).collect();
        let series = vec![
            Series::new("training return (mean ± sd)", mean.clone()).band(plus_minus(&mean, &sd)),
            Series::new("eval return", evals.clone())
                .line_markers()
                .error_bars(plus_minus(&evals, &eval_sd)),
            Series::new("solved", vec![(0.0, -200.0), (100_000.0, -200.0)]).dashed(),
        ];
        line_plot(&path, "SAC on Pendulum-v1", "env steps", "return", &series).unwrap();
        // Written atomically: nothing is left beside it.
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
        let (w, h, rgb) = decode(&path);
        assert_eq!((w, h), (1000, 640));
        assert_drawn(&rgb);
        for c in &PALETTE[..3] {
            assert!(count(&rgb, *c) > 200, "colour {c:?} missing");
        }
        keep_sample(&path);
    }

    #[test]
    fn log_x_plot_clips_lines_at_a_fixed_y_range() {
        let dir = temp_dir("logx");
        let path = dir.join("regret_logx.png");
        let ts: Vec<f64> = (0..=400).map(|i| 10f64.powf(i as f64 / 100.0)).collect();
        let curve = |f: &dyn Fn(f64) -> f64| ts.iter().map(|&t| (t, f(t))).collect::<Vec<_>>();
        let series = vec![
            Series::new("UCB1", curve(&|t| 6.0 * t.ln())),
            Series::new("Thompson sampling", curve(&|t| 2.5 * t.ln())),
            Series::new("ε-greedy (ε=0.1)", curve(&|t| 0.05 * t)),
            Series::new("Lai–Robbins lower bound", curve(&|t| 2.0 * t.ln())).dashed(),
            Series::new("UCB1 upper bound (Auer)", curve(&|t| 40.0 * t.ln())).dashed(),
        ];
        let opts = PlotOptions {
            log_x: true,
            x_range: Some((1.0, 10_000.0)),
            y_range: Some((0.0, 120.0)),
            ..PlotOptions::default()
        };
        line_plot_with(
            &path,
            "Bernoulli bandit, K=10, 200 runs: regret vs log t",
            "t (log scale)",
            "Regret R(t)",
            &series,
            &opts,
        )
        .unwrap();
        let (w, h, rgb) = decode(&path);
        assert_eq!((w, h), (1000, 640));
        assert_drawn(&rgb);
        keep_sample(&path);

        // Nothing is drawn above the plot frame's top except the title: the steep bound is
        // clipped, not flattened along the frame.
        let img = render_line_plot("", "t", "R", &series[4..], &opts).unwrap();
        let bound = PALETTE[0];
        let top_rows = img.rgb[..img.width as usize * 3 * 30].chunks(3);
        assert_eq!(
            top_rows
                .filter(|p| p == &[bound.0, bound.1, bound.2])
                .count(),
            0
        );
    }

    #[test]
    fn small_plots_and_markers() {
        let dir = temp_dir("small");
        let path = dir.join("small.png");
        let series = vec![
            Series::new(
                "a",
                vec![(1.0, 0.1), (2.0, 0.5), (3.0, f64::NAN), (4.0, 0.7)],
            )
            .markers(),
            Series::new("", vec![(1.0, 0.3), (4.0, 0.2)]),
        ];
        let opts = PlotOptions {
            width: 480,
            height: 320,
            ..PlotOptions::default()
        };
        line_plot_with(&path, "small", "x", "y", &series, &opts).unwrap();
        let (w, h, rgb) = decode(&path);
        assert_eq!((w, h), (480, 320));
        assert_drawn(&rgb);
        keep_sample(&path);
    }

    #[test]
    fn empty_and_degenerate_plots_still_draw_axes() {
        let opts = PlotOptions::default();
        let img = render_line_plot("nothing yet", "x", "y", &[], &opts).unwrap();
        assert_drawn(&img.rgb);
        let one = [Series::new("one point", vec![(5.0, 5.0)]).markers()];
        let img = render_line_plot("one point", "x", "y", &one, &opts).unwrap();
        assert!(count(&img.rgb, PALETTE[0]) > 10);
    }

    #[test]
    fn invalid_plots_are_errors() {
        let opts = PlotOptions::default();
        let bad_spread = [Series::new("s", vec![(0.0, 0.0), (1.0, 1.0)]).band(vec![(0.0, 1.0)])];
        assert!(matches!(
            render_line_plot("", "", "", &bad_spread, &opts),
            Err(PlotError::Invalid(_))
        ));
        let tiny = PlotOptions {
            width: 50,
            ..PlotOptions::default()
        };
        assert!(render_line_plot("", "", "", &[], &tiny).is_err());
        let log0 = PlotOptions {
            log_x: true,
            x_range: Some((0.0, 10.0)),
            ..PlotOptions::default()
        };
        assert!(render_line_plot("", "", "", &[], &log0).is_err());
        let huge = PlotOptions {
            width: 100_000,
            ..PlotOptions::default()
        };
        assert!(render_line_plot("", "", "", &[], &huge).is_err());
        let map = Heatmap::new("", 2, 2, vec![1.0; 3]);
        assert!(matches!(map.render(), Err(PlotError::Invalid(_))));
        let map = Heatmap::new("", usize::MAX, 2, vec![1.0; 4]);
        let _ = map.image_size();
        assert!(matches!(map.render(), Err(PlotError::Invalid(_))));
        let map = Heatmap {
            cell_px: 1_000,
            ..Heatmap::new("", 10, 10, vec![1.0; 100])
        };
        assert!(matches!(map.render(), Err(PlotError::Invalid(_))));
    }

    #[test]
    fn heatmap_has_the_expected_size_and_colours() {
        let dir = temp_dir("heat");
        let path = dir.join("heatmap.png");
        let n = 5;
        let values: Vec<f64> = (0..n * n)
            .map(|i| {
                let (r, c) = ((i / n) as f64, (i % n) as f64);
                (r + c - 4.0) / 2.0
            })
            .collect();
        let mut map = Heatmap::new("true reward (z-score)", n, n, values);
        map.scale = ColourScale::Diverging { limit: 2.0 };
        map.colour_bar_label = "z-score".into();
        map.write(&path).unwrap();
        let (w, h, rgb) = decode(&path);
        assert_eq!((w, h), map.image_size());
        assert_drawn(&rgb);
        // The saturated corners: full red and full blue.
        let (red, blue) = (map.scale.colour(2.0), map.scale.colour(-2.0));
        assert!(count(&rgb, red) > 1000, "red missing");
        assert!(count(&rgb, blue) > 1000, "blue missing");
        keep_sample(&path);

        let seq = Heatmap {
            scale: ColourScale::Sequential { min: 0.0, max: 1.0 },
            decimals: Some(1),
            colour_bar_label: "value".into(),
            ..Heatmap::new(
                "sequential 8×12",
                8,
                12,
                (0..96).map(|i| f64::from(i) / 95.0).collect(),
            )
        };
        let path = dir.join("heatmap_seq.png");
        seq.write(&path).unwrap();
        let (w, h, rgb) = decode(&path);
        assert_eq!((w, h), seq.image_size());
        assert_drawn(&rgb);
        keep_sample(&path);

        // A large grid: small cells, no numbers, every row and column still numbered.
        let big = Heatmap::new(
            "20×20 gridworld",
            20,
            20,
            (0..400).map(|i| f64::from(i % 37) - 18.0).collect(),
        );
        assert_eq!(big.cell_px, 24);
        let path = dir.join("heatmap_20x20.png");
        big.write(&path).unwrap();
        let (w, h, rgb) = decode(&path);
        assert_eq!((w, h), big.image_size());
        assert_drawn(&rgb);
        keep_sample(&path);
    }

    #[test]
    fn diverging_colours_span_blue_white_red() {
        let s = ColourScale::Diverging { limit: 1.0 };
        assert_eq!(s.colour(0.0), WHITE);
        assert_eq!(s.colour(1.0).0, 255);
        assert_eq!(s.colour(5.0), s.colour(1.0));
        assert_eq!(s.colour(-1.0).2, 255);
        assert_eq!(viridis(0.0), RGBColor(68, 1, 84));
        assert_eq!(viridis(1.0), RGBColor(253, 231, 37));
    }

    #[test]
    fn tick_labels() {
        let u = TickUnit::for_ticks(20_000.0, 100_000.0);
        assert_eq!(u.format(40_000.0), "40k");
        let u = TickUnit::for_ticks(250_000.0, 1_500_000.0);
        assert_eq!(u.format(1_250_000.0), "1.25M");
        let u = TickUnit::for_ticks(500_000.0, 2_000_000.0);
        assert_eq!(u.format(1_500_000.0), "1.5M");
        let u = TickUnit::for_ticks(0.25, 1.0);
        assert_eq!(u.format(-0.0), "0.00");
        assert_eq!(u.format(0.75), "0.75");
        let u = TickUnit::for_ticks(0.2, 1.0);
        assert_eq!(u.format(0.6000000000000001), "0.6");
        let u = TickUnit::for_ticks(200.0, 1400.0);
        assert_eq!(u.format(-1400.0), "\u{2212}1400");
        assert_eq!(u.format(0.0), "0");
        let u = TickUnit::for_ticks(5_000.0, 50_000.0);
        assert_eq!(u.format(0.0), "0");
        assert_eq!(u.format(-15_000.0), "\u{2212}15k");
        let (major, minor) = log_ticks(0.0, 4.0);
        assert_eq!(major, vec![0.0, 1.0, 2.0, 3.0, 4.0]);
        assert_eq!(minor.len(), 4 * 8);
        let (major, _) = log_ticks(0.0, 0.9);
        assert_eq!(major.len(), 3); // 1, 2, 5
    }

    #[test]
    fn segments_are_clipped_to_the_box() {
        let b = ((0.0, 1.0), (0.0, 1.0));
        assert_eq!(
            clip_segment((0.5, 0.5), (0.5, 2.0), b.0, b.1),
            Some(((0.5, 0.5), (0.5, 1.0)))
        );
        assert_eq!(clip_segment((2.0, 2.0), (3.0, 3.0), b.0, b.1), None);
    }
}
