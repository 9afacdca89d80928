//! Figures rendered with plotters, each written both as `STEM.png`
//! (bitmap, [`SIZE`] pixels) and `STEM.svg`.
//!
//! Text is drawn with the DejaVu Sans font embedded in the binary
//! (`assets/fonts/DejaVuSans.ttf`, licence in `assets/fonts/LICENSE-DejaVu.txt`),
//! registered with plotters' `ab_glyph` backend under the family name
//! `"sans-serif"`, so no system fontconfig is needed.
//!
//! Inputs are plain data, independent of the rest of the crate. Colours are
//! taken from [`PALETTE`] by **series order** (index 0 blue, 1 black, 2 red,
//! then further colours), so pass the series in ascending β order
//! (β<0, β=0, β>0) and in the same order to every figure to keep colours
//! consistent across figures. NaN (and, on the log axis, non-positive)
//! values are skipped; lines are broken at skipped points. Empty input gives
//! an empty, labelled chart.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use anyhow::{anyhow, Result};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

/// Size of the PNG (and nominal size of the SVG) in pixels.
pub const SIZE: (u32, u32) = (900, 540);

/// Font family name used for all text.
///
/// Use **even** pixel sizes with it: plotters 0.3.7's `ab_glyph` renderer
/// places each glyph at `trunc(size/2 + top)`, so odd sizes shift glyphs
/// by ±½ px depending on their height (periods visibly float at size 15).
const FONT: &str = "sans-serif";

static FONT_BYTES: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// Series colours by index: blue (β<0), black (β=0), red (β>0), then more; 16, so a
/// 15-value β sweep has no two lines of one colour.
pub const PALETTE: [RGBColor; 16] = [
    RGBColor(31, 88, 200),   // blue
    RGBColor(30, 30, 30),    // black
    RGBColor(210, 35, 35),   // red
    RGBColor(30, 150, 60),   // green
    RGBColor(235, 130, 0),   // orange
    RGBColor(130, 60, 170),  // purple
    RGBColor(140, 90, 50),   // brown
    RGBColor(0, 160, 170),   // teal
    RGBColor(230, 90, 170),  // pink
    RGBColor(130, 130, 0),   // olive
    RGBColor(0, 0, 120),     // navy
    RGBColor(150, 150, 150), // grey
    RGBColor(110, 180, 250), // light blue
    RGBColor(120, 0, 0),     // maroon
    RGBColor(120, 210, 60),  // light green
    RGBColor(200, 160, 0),   // gold
];

/// Colour of the `i`-th series (cycles through [`PALETTE`]).
pub fn series_color(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// A central line with a confidence band, e.g. the across-seed median of a
/// per-seed curve with a bootstrap CI. `x`, `median`, `lo` and `hi` must have
/// the same length (extra elements of the longer ones are ignored); points
/// where any of them is NaN are skipped.
#[derive(Debug, Clone, Default)]
pub struct Band {
    pub label: String,
    pub x: Vec<f64>,
    /// Central line (median across seeds, or a mean for training curves).
    pub median: Vec<f64>,
    pub lo: Vec<f64>,
    pub hi: Vec<f64>,
}

/// One point of [`fig_vs_param`]: `(x, point, lo, hi)`.
pub type ParamPoint = (f64, f64, f64, f64);

/// A labelled series of [`ParamPoint`]s.
pub type ParamSeries = (String, Vec<ParamPoint>);

/// Register the embedded font with plotters (idempotent, thread-safe).
pub fn ensure_font() -> Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, FONT_BYTES).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(anyhow!("embedded DejaVuSans.ttf could not be parsed"))
    }
}

/// A figure that can be drawn on any plotters backend.
pub trait Figure {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>;
}

/// `stem` with `.ext` appended (keeps dots already in the file name).
fn with_suffix(stem: &Path, ext: &str) -> PathBuf {
    let mut s = stem.as_os_str().to_owned();
    s.push(".");
    s.push(ext);
    PathBuf::from(s)
}

fn pe<E: std::error::Error + Send + Sync>(e: DrawingAreaErrorKind<E>) -> anyhow::Error {
    anyhow!("plotting failed: {e}")
}

/// Draw `fig` to `STEM.png` (bitmap) and `STEM.svg`, creating the parent
/// directory if needed. Returns the two paths.
pub fn render_both<F: Figure>(
    stem: &Path,
    size: (u32, u32),
    fig: &F,
) -> Result<(PathBuf, PathBuf)> {
    ensure_font()?;
    if let Some(dir) = stem.parent() {
        if !dir.as_os_str().is_empty() {
            std::fs::create_dir_all(dir)?;
        }
    }
    let png = with_suffix(stem, "png");
    let svg = with_suffix(stem, "svg");
    {
        let root = BitMapBackend::new(&png, size).into_drawing_area();
        root.fill(&WHITE).map_err(pe)?;
        fig.draw(&root)?;
        root.present().map_err(pe)?;
    }
    {
        let root = SVGBackend::new(&svg, size).into_drawing_area();
        root.fill(&WHITE).map_err(pe)?;
        fig.draw(&root)?;
        root.present().map_err(pe)?;
    }
    Ok((png, svg))
}

// ---------------------------------------------------------------------------
// Ranges and layout helpers
// ---------------------------------------------------------------------------

/// Tick label: integers without decimals, otherwise about four significant
/// digits with trailing zeros trimmed.
fn fmt_tick(v: f64) -> String {
    if !v.is_finite() {
        return String::new();
    }
    let scale = v.abs().max(1.0);
    if (v - v.round()).abs() < 1e-9 * scale {
        let r = v.round();
        return format!("{}", if r == 0.0 { 0.0 } else { r });
    }
    let decimals = (3 - v.abs().log10().floor() as i32).clamp(0, 8) as usize;
    let s = format!("{v:.decimals$}");
    let s = if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    };
    if s == "-0" {
        "0".to_string()
    } else {
        s
    }
}

/// Log-axis tick label: powers of ten as `10ⁿ` (superscript exponent),
/// anything else via [`fmt_tick`].
fn fmt_log_tick(v: f64) -> String {
    const SUP: [char; 10] = ['⁰', '¹', '²', '³', '⁴', '⁵', '⁶', '⁷', '⁸', '⁹'];
    if !(v > 0.0 && v.is_finite()) {
        return String::new();
    }
    let e = v.log10();
    if (e - e.round()).abs() > 1e-9 {
        return fmt_tick(v);
    }
    let e = e.round() as i64;
    let mut s = String::from("10");
    if e < 0 {
        s.push('⁻');
    }
    for d in e.unsigned_abs().to_string().bytes() {
        s.push(SUP[(d - b'0') as usize]);
    }
    s
}

/// Min and max of the finite values, if any.
fn finite_range(values: impl IntoIterator<Item = f64>) -> Option<(f64, f64)> {
    values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold(None, |acc, v| match acc {
            None => Some((v, v)),
            Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
        })
}

/// Range padded by `frac` of its span on both sides; degenerate ranges are
/// widened; `None` becomes `0..1`.
fn padded(r: Option<(f64, f64)>, frac: f64) -> (f64, f64) {
    // Halves: the span of values near ±f64::MAX (a worst return of −1.8e308) overflows.
    let (lo, hi) = match r {
        None => (0.0, 1.0),
        Some((lo, hi))
            if hi / 2.0 - lo / 2.0 <= f64::EPSILON * (lo.abs() / 2.0 + hi.abs() / 2.0).max(0.5) =>
        {
            let d = (lo.abs() * 0.05).max(0.5);
            (lo - d, hi + d)
        }
        Some((lo, hi)) => {
            let d = (hi / 2.0 - lo / 2.0) * frac;
            (lo - d - d, hi + d + d)
        }
    };
    finite_span(lo, hi)
}

/// `lo..hi` narrowed to what plotters can lay out: finite ends and a finite span (an
/// infinite one makes its tick search loop forever).
fn finite_span(lo: f64, hi: f64) -> (f64, f64) {
    let (lo, hi) = (lo.max(-f64::MAX), hi.min(f64::MAX));
    if (hi - lo).is_finite() {
        (lo, hi)
    } else {
        (lo.max(-f64::MAX / 2.0), hi.min(f64::MAX / 2.0))
    }
}

/// Corner with the fewest data points (in normalised coordinates), so the
/// legend hides as little data as possible.
fn legend_corner(points: &[(f64, f64)], xr: (f64, f64), yr: (f64, f64)) -> SeriesLabelPosition {
    // Preference order on ties.
    let corners = [
        (SeriesLabelPosition::UpperRight, 1.0, 1.0),
        (SeriesLabelPosition::LowerRight, 1.0, 0.0),
        (SeriesLabelPosition::UpperLeft, 0.0, 1.0),
        (SeriesLabelPosition::LowerLeft, 0.0, 0.0),
    ];
    let (bw, bh) = (0.3, 0.35);
    let norm = |v: f64, (lo, hi): (f64, f64)| (v - lo) / (hi - lo);
    let mut best = (usize::MAX, 0);
    for (ci, &(_, cx, cy)) in corners.iter().enumerate() {
        let count = points
            .iter()
            .filter(|&&(x, y)| {
                let (u, v) = (norm(x, xr), norm(y, yr));
                (u - cx).abs() <= bw && (v - cy).abs() <= bh
            })
            .count();
        if count < best.0 {
            best = (count, ci);
        }
    }
    corners[best.1].0.clone()
}

/// Split `(x, y)` pairs into runs without NaN/infinite values.
fn finite_runs(points: impl IntoIterator<Item = (f64, f64)>) -> Vec<Vec<(f64, f64)>> {
    let mut runs = vec![Vec::new()];
    for (x, y) in points {
        if x.is_finite() && y.is_finite() {
            runs.last_mut().unwrap().push((x, y));
        } else if !runs.last().unwrap().is_empty() {
            runs.push(Vec::new());
        }
    }
    runs.retain(|r| !r.is_empty());
    runs
}

/// Runs of `(x, lo, mid, hi)` where all four are finite.
fn band_runs(b: &Band) -> Vec<Vec<(f64, f64, f64, f64)>> {
    let mut runs = vec![Vec::new()];
    let n =
        b.x.len()
            .min(b.median.len())
            .min(b.lo.len())
            .min(b.hi.len());
    for i in 0..n {
        let p = (b.x[i], b.lo[i], b.median[i], b.hi[i]);
        if p.0.is_finite() && p.1.is_finite() && p.2.is_finite() && p.3.is_finite() {
            runs.last_mut().unwrap().push(p);
        } else if !runs.last().unwrap().is_empty() {
            runs.push(Vec::new());
        }
    }
    runs.retain(|r| !r.is_empty());
    runs
}

/// Largest even caption font size (at most 24, at least 12) at which
/// `title` fits the width of `root` with some margin, so long titles (e.g.
/// with facet descriptions) shrink instead of being clipped.
fn caption_size<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, title: &str) -> u32 {
    let avail = root.dim_in_pixel().0.saturating_sub(40);
    let mut size = 24;
    while size > 12 {
        match root.estimate_text_size(title, &(FONT, size).into_text_style(root)) {
            Ok((w, _)) if w > avail => size -= 2,
            _ => break,
        }
    }
    size
}

type Chart2d<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Build a linear-axes chart with the common look.
fn linear_chart<'a, DB: DrawingBackend>(
    root: &'a DrawingArea<DB, Shift>,
    title: &str,
    xlabel: &str,
    ylabel: &str,
    xr: (f64, f64),
    yr: (f64, f64),
) -> Result<Chart2d<'a, DB>> {
    let mut chart = ChartBuilder::on(root)
        .caption(title, (FONT, caption_size(root, title)))
        .margin(14)
        .margin_right(34)
        .x_label_area_size(52)
        .y_label_area_size(72)
        .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
        .map_err(pe)?;
    chart
        .configure_mesh()
        .x_desc(xlabel)
        .y_desc(ylabel)
        .label_style((FONT, 16))
        .axis_desc_style((FONT, 18))
        .light_line_style(RGBColor(246, 246, 246))
        .bold_line_style(RGBColor(220, 220, 220))
        .x_label_formatter(&|v: &f64| fmt_tick(*v))
        .x_labels(10)
        .y_labels(8)
        .y_label_formatter(&|v: &f64| fmt_tick(*v))
        .draw()
        .map_err(pe)?;
    Ok(chart)
}

/// Draw the legend box at `pos`.
fn draw_legend<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    pos: SeriesLabelPosition,
) -> Result<()> {
    chart
        .configure_series_labels()
        .position(pos)
        .margin(12)
        .legend_area_size(34)
        .label_font((FONT, 16))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(160, 160, 160))
        .draw()
        .map_err(pe)?;
    Ok(())
}

/// Bands (translucent CI + thick central line) with legend entries.
fn draw_bands<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart2d<'a, DB>,
    series: &[Band],
) -> Result<()> {
    // All CI polygons first, so no band covers another series' line.
    for (i, b) in series.iter().enumerate() {
        let c = series_color(i);
        for run in band_runs(b) {
            let poly: Vec<(f64, f64)> = run
                .iter()
                .map(|p| (p.0, p.3))
                .chain(run.iter().rev().map(|p| (p.0, p.1)))
                .collect();
            chart
                .draw_series(std::iter::once(Polygon::new(poly, c.mix(0.16).filled())))
                .map_err(pe)?;
        }
    }
    for (i, b) in series.iter().enumerate() {
        let c = series_color(i);
        let runs = band_runs(b);
        for (r, run) in runs.iter().enumerate() {
            let ann = chart
                .draw_series(LineSeries::new(
                    run.iter().map(|p| (p.0, p.2)),
                    c.stroke_width(2),
                ))
                .map_err(pe)?;
            if r == 0 {
                ann.label(b.label.clone()).legend(move |(x, y)| {
                    EmptyElement::at((x, y))
                        + Rectangle::new([(0, -6), (22, 6)], c.mix(0.16).filled())
                        + PathElement::new(vec![(0, 0), (22, 0)], c.stroke_width(2))
                });
            }
        }
        if runs.is_empty() {
            // Keep the legend entry even without data.
            chart
                .draw_series(std::iter::empty::<PathElement<(f64, f64)>>())
                .map_err(pe)?
                .label(format!("{} (no data)", b.label))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 22, y)], c.stroke_width(2))
                });
        }
    }
    Ok(())
}

fn band_points(series: &[Band]) -> Vec<(f64, f64)> {
    series
        .iter()
        .flat_map(band_runs)
        .flatten()
        .flat_map(|p| [(p.0, p.1), (p.0, p.2), (p.0, p.3)])
        .collect()
}

// ---------------------------------------------------------------------------
// 1. Moving-window quantile
// ---------------------------------------------------------------------------

struct MovingQuantileFig<'a> {
    series: &'a [Band],
    one_seed: &'a [(String, Vec<f64>)],
    title: &'a str,
    ylabel: &'a str,
}

impl MovingQuantileFig<'_> {
    /// Index of the band a single-seed curve belongs to (same label, else
    /// same position) and the curve as `(x, y)` points.
    fn one_seed_curves(&self) -> Vec<(usize, Vec<(f64, f64)>)> {
        self.one_seed
            .iter()
            .enumerate()
            .map(|(j, (label, ys))| {
                let idx = self
                    .series
                    .iter()
                    .position(|b| &b.label == label)
                    .unwrap_or(j);
                let xs: Vec<f64> = match self.series.get(idx) {
                    Some(b) if b.x.len() == ys.len() => b.x.clone(),
                    _ => (1..=ys.len()).map(|k| k as f64).collect(),
                };
                (idx, xs.into_iter().zip(ys.iter().copied()).collect())
            })
            .collect()
    }
}

impl Figure for MovingQuantileFig<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let curves = self.one_seed_curves();
        let mut pts = band_points(self.series);
        pts.extend(curves.iter().flat_map(|c| c.1.iter().copied()));
        let xr = padded(finite_range(pts.iter().map(|p| p.0)), 0.0);
        let yr = padded(finite_range(pts.iter().map(|p| p.1)), 0.06);
        let mut chart = linear_chart(root, self.title, "test run", self.ylabel, xr, yr)?;
        draw_bands(&mut chart, self.series)?;
        for (k, (idx, curve)) in curves.iter().enumerate() {
            let c = series_color(*idx);
            for (r, run) in finite_runs(curve.iter().copied()).into_iter().enumerate() {
                let ann = chart
                    .draw_series(LineSeries::new(run, c.mix(0.55).stroke_width(1)))
                    .map_err(pe)?;
                if k == 0 && r == 0 {
                    ann.label("single seed (thin)").legend(|(x, y)| {
                        PathElement::new(
                            vec![(x, y), (x + 22, y)],
                            RGBColor(120, 120, 120).stroke_width(1),
                        )
                    });
                }
            }
        }
        draw_legend(&mut chart, legend_corner(&pts, xr, yr))?;
        Ok(())
    }
}

/// Moving-window σ-quantile of test returns: per β the median across seeds
/// (thick line) with a translucent CI band, plus one seed's curve per β
/// drawn thin in the same colour. x = test-run index.
///
/// A `one_seed` entry is coloured like the band with the same label (or,
/// failing that, the band at the same position) and drawn against that
/// band's `x` when the lengths agree, otherwise against `1, 2, …`.
pub fn fig_moving_quantile(
    path_stem: &Path,
    series: &[Band],
    one_seed: &[(String, Vec<f64>)],
    title: &str,
    ylabel: &str,
) -> Result<()> {
    let fig = MovingQuantileFig {
        series,
        one_seed,
        title,
        ylabel,
    };
    render_both(path_stem, SIZE, &fig).map(|_| ())
}

// ---------------------------------------------------------------------------
// 2. Lower tail (ECDF, log y)
// ---------------------------------------------------------------------------

struct LowerTailFig<'a> {
    ecdfs: &'a [(String, Vec<(f64, f64)>)],
    title: &'a str,
    xlabel: &'a str,
    ylabel: &'a str,
}

impl Figure for LowerTailFig<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let clean: Vec<Vec<(f64, f64)>> = self
            .ecdfs
            .iter()
            .map(|(_, pts)| {
                let mut v: Vec<(f64, f64)> = pts
                    .iter()
                    .copied()
                    .filter(|&(x, y)| x.is_finite() && y.is_finite() && y > 0.0)
                    .collect();
                v.sort_by(|a, b| a.0.total_cmp(&b.0));
                v
            })
            .collect();
        let all: Vec<(f64, f64)> = clean.iter().flatten().copied().collect();
        let xr = padded(finite_range(all.iter().map(|p| p.0)), 0.03);
        let (ymin, ymax) = finite_range(all.iter().map(|p| p.1)).unwrap_or((1e-4, 1.0));
        let y_lo = 10f64.powf(ymin.log10().floor()).min(1e-4);
        let y_hi = if ymax > 1.0 {
            10f64.powf(ymax.log10().ceil())
        } else {
            1.0
        };

        let mut chart = ChartBuilder::on(root)
            .caption(self.title, (FONT, caption_size(root, self.title)))
            .margin(14)
            .margin_right(34)
            .x_label_area_size(52)
            .y_label_area_size(72)
            .build_cartesian_2d(xr.0..xr.1, (y_lo..y_hi).log_scale())
            .map_err(pe)?;
        chart
            .configure_mesh()
            .x_desc(self.xlabel)
            .y_desc(self.ylabel)
            .label_style((FONT, 16))
            .axis_desc_style((FONT, 18))
            .light_line_style(RGBColor(246, 246, 246))
            .bold_line_style(RGBColor(220, 220, 220))
            .x_label_formatter(&|v: &f64| fmt_tick(*v))
            .x_labels(10)
            .y_label_formatter(&|y: &f64| fmt_log_tick(*y))
            .draw()
            .map_err(pe)?;

        for (i, ((label, _), pts)) in self.ecdfs.iter().zip(&clean).enumerate() {
            let c = series_color(i);
            // Right-continuous step function through the points, extended
            // to the right edge at the last level.
            let mut step = Vec::with_capacity(2 * pts.len() + 1);
            for (k, &(x, y)) in pts.iter().enumerate() {
                if k > 0 {
                    step.push((x, pts[k - 1].1));
                }
                step.push((x, y));
            }
            let legend_label = if pts.is_empty() {
                format!("{label} (no data)")
            } else {
                label.clone()
            };
            chart
                .draw_series(LineSeries::new(step, c.stroke_width(2)))
                .map_err(pe)?
                .label(legend_label)
                .legend(move |(x, y)| {
                    EmptyElement::at((x, y))
                        + PathElement::new(vec![(0, 0), (22, 0)], c.stroke_width(2))
                        + Circle::new((11, 0), 3, c.filled())
                });
            chart
                .draw_series(pts.iter().map(|&p| Circle::new(p, 3, c.filled())))
                .map_err(pe)?;
        }
        // Legend placement on the log scale.
        let norm_pts: Vec<(f64, f64)> = all.iter().map(|&(x, y)| (x, y.log10())).collect();
        let pos = legend_corner(&norm_pts, xr, (y_lo.log10(), y_hi.log10()));
        draw_legend(&mut chart, pos)?;
        Ok(())
    }
}

/// Lower tail of the test-return distribution: per β, the empirical CDF
/// points `(return, P̂(R ≤ return))` (or counts) below the median, drawn as a
/// right-continuous step function with markers on a log y axis. The y range
/// is at least `1e-4..1` (extended down to the smallest positive value, and
/// up to the next power of ten for counts > 1). Non-positive y are skipped.
pub fn fig_lower_tail(
    path_stem: &Path,
    ecdfs: &[(String, Vec<(f64, f64)>)],
    title: &str,
    xlabel: &str,
    ylabel: &str,
) -> Result<()> {
    let fig = LowerTailFig {
        ecdfs,
        title,
        xlabel,
        ylabel,
    };
    render_both(path_stem, SIZE, &fig).map(|_| ())
}

// ---------------------------------------------------------------------------
// 3. Training curves
// ---------------------------------------------------------------------------

struct BandsFig<'a> {
    series: &'a [Band],
    title: &'a str,
    xlabel: &'a str,
    ylabel: &'a str,
}

impl Figure for BandsFig<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let pts = band_points(self.series);
        let xr = padded(finite_range(pts.iter().map(|p| p.0)), 0.0);
        let yr = padded(finite_range(pts.iter().map(|p| p.1)), 0.05);
        let mut chart = linear_chart(root, self.title, self.xlabel, self.ylabel, xr, yr)?;
        draw_bands(&mut chart, self.series)?;
        draw_legend(&mut chart, legend_corner(&pts, xr, yr))?;
        Ok(())
    }
}

/// Training curves: per β the mean training return per episode (`median`
/// field of the [`Band`]) with its CI band.
pub fn fig_training(
    path_stem: &Path,
    series: &[Band],
    title: &str,
    xlabel: &str,
    ylabel: &str,
) -> Result<()> {
    let fig = BandsFig {
        series,
        title,
        xlabel,
        ylabel,
    };
    render_both(path_stem, SIZE, &fig).map(|_| ())
}

// ---------------------------------------------------------------------------
// 4. Statistic vs a parameter (e.g. tail quantile vs pole length)
// ---------------------------------------------------------------------------

struct VsParamFig<'a> {
    series: &'a [ParamSeries],
    xlabel: &'a str,
    ylabel: &'a str,
    title: &'a str,
}

impl Figure for VsParamFig<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let xs = finite_range(self.series.iter().flat_map(|s| s.1.iter().map(|p| p.0)));
        let span = xs.map(|(a, b)| b - a).filter(|s| *s > 0.0).unwrap_or(1.0);
        let k = self.series.len();
        // Horizontal dodge so overlapping error bars stay readable.
        let dodge = |i: usize| (i as f64 - (k as f64 - 1.0) / 2.0) * 0.012 * span;
        let pts: Vec<(f64, f64)> = self
            .series
            .iter()
            .enumerate()
            .flat_map(|(i, s)| {
                s.1.iter().flat_map(move |p| {
                    [
                        (p.0 + dodge(i), p.1),
                        (p.0 + dodge(i), p.2),
                        (p.0 + dodge(i), p.3),
                    ]
                })
            })
            .filter(|p| p.0.is_finite() && p.1.is_finite())
            .collect();
        let xr = padded(finite_range(pts.iter().map(|p| p.0)), 0.06);
        let yr = padded(finite_range(pts.iter().map(|p| p.1)), 0.08);
        let mut chart = linear_chart(root, self.title, self.xlabel, self.ylabel, xr, yr)?;
        for (i, (label, data)) in self.series.iter().enumerate() {
            let c = series_color(i);
            let d = dodge(i);
            let mut sorted: Vec<ParamPoint> = data.clone();
            sorted.sort_by(|a, b| a.0.total_cmp(&b.0));
            // Error bars (vertical line + caps), drawn where lo/hi are finite.
            for &(x, _, lo, hi) in &sorted {
                if !(x.is_finite() && lo.is_finite() && hi.is_finite()) {
                    continue;
                }
                let x = x + d;
                chart
                    .draw_series([
                        EmptyElement::at((x, lo))
                            + PathElement::new(vec![(-5, 0), (5, 0)], c.stroke_width(2)),
                        EmptyElement::at((x, hi))
                            + PathElement::new(vec![(-5, 0), (5, 0)], c.stroke_width(2)),
                    ])
                    .map_err(pe)?;
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(x, lo), (x, hi)],
                        c.stroke_width(2),
                    )))
                    .map_err(pe)?;
            }
            let line: Vec<(f64, f64)> = sorted.iter().map(|p| (p.0 + d, p.1)).collect();
            let runs = finite_runs(line.iter().copied());
            let mut first = true;
            for run in &runs {
                let ann = chart
                    .draw_series(LineSeries::new(run.iter().copied(), c.stroke_width(2)))
                    .map_err(pe)?;
                if first {
                    ann.label(label.clone()).legend(move |(x, y)| {
                        EmptyElement::at((x, y))
                            + PathElement::new(vec![(0, 0), (22, 0)], c.stroke_width(2))
                            + Circle::new((11, 0), 4, c.filled())
                    });
                    first = false;
                }
                chart
                    .draw_series(run.iter().map(|&p| Circle::new(p, 5, c.filled())))
                    .map_err(pe)?;
            }
            if runs.is_empty() {
                chart
                    .draw_series(std::iter::empty::<PathElement<(f64, f64)>>())
                    .map_err(pe)?
                    .label(format!("{label} (no data)"))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 22, y)], c.stroke_width(2))
                    });
            }
        }
        draw_legend(&mut chart, legend_corner(&pts, xr, yr))?;
        Ok(())
    }
}

/// A statistic vs a parameter (e.g. tail quantile vs pole length) per β:
/// each point `(x, point, lo, hi)` is drawn as a marker with a vertical
/// error bar `lo..hi`, joined by lines in x order. Series are dodged
/// horizontally by ±1.2% of the x span per series so bars do not overlap.
/// Points with NaN `x`/`point` are skipped (bars need finite `lo` and `hi`).
pub fn fig_vs_param(
    path_stem: &Path,
    series: &[ParamSeries],
    xlabel: &str,
    ylabel: &str,
    title: &str,
) -> Result<()> {
    let fig = VsParamFig {
        series,
        xlabel,
        ylabel,
        title,
    };
    render_both(path_stem, SIZE, &fig).map(|_| ())
}

// ---------------------------------------------------------------------------
// 5. Tail statistics vs a numeric axis (2 × 2 panels)
// ---------------------------------------------------------------------------

/// Symmetric-log transform `sign(x)·log10(1 + |x|/c)`: linear near 0 (within
/// `c`), logarithmic beyond, defined for both signs and 0.
pub fn symlog(x: f64, c: f64) -> f64 {
    x.signum() * (1.0 + x.abs() / c).log10()
}

/// The symlog scale for axis values `xs`: `Some(c)` with `c` = the smallest nonzero |x|
/// when the values have both signs (so every value off 0 sits in the log part), `None`
/// (a linear axis) otherwise.
pub fn symlog_threshold(xs: &[f64]) -> Option<f64> {
    let both = xs.iter().any(|&x| x < 0.0) && xs.iter().any(|&x| x > 0.0);
    let c = xs
        .iter()
        .map(|x| x.abs())
        .filter(|&x| x > 0.0)
        .fold(f64::INFINITY, f64::min);
    (both && c.is_finite()).then_some(c)
}

/// Inverse of [`symlog`].
pub fn symlog_inv(t: f64, c: f64) -> f64 {
    t.signum() * c * (10f64.powf(t.abs()) - 1.0)
}

/// An f64 axis whose ticks sit exactly at given values (the real β values of a sweep,
/// the centres of heatmap cells). plotters' `WithKeyPoints` over `RangedCoordf64` has no
/// `ValueFormatter`, so `configure_mesh` refuses it; this axis formats by `Debug` and every
/// caller sets its own label formatter.
struct KeyTicks {
    inner: RangedCoordf64,
    keys: Vec<f64>,
}

impl KeyTicks {
    fn new(r: std::ops::Range<f64>, keys: Vec<f64>) -> Self {
        KeyTicks {
            inner: r.into(),
            keys,
        }
    }
}

impl plotters::coord::ranged1d::Ranged for KeyTicks {
    type FormatOption = plotters::coord::ranged1d::DefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        self.inner.map(value, limit)
    }

    fn key_points<H: plotters::coord::ranged1d::KeyPointHint>(&self, _hint: H) -> Vec<f64> {
        self.keys.clone()
    }

    fn range(&self) -> std::ops::Range<f64> {
        self.inner.range()
    }
}

/// One panel of [`fig_vs_axis`]: title, y label and its series.
pub type AxisPanel = (String, String, Vec<ParamSeries>);

struct VsAxisFig<'a> {
    panels: &'a [AxisPanel],
    xlabel: &'a str,
    title: &'a str,
    /// `Some(c)`: symlog x with linear threshold `c`.
    symlog: Option<f64>,
}

impl VsAxisFig<'_> {
    fn tx(&self, x: f64) -> f64 {
        match self.symlog {
            Some(c) => symlog(x, c),
            None => x,
        }
    }
}

impl Figure for VsAxisFig<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let size = caption_size(root, self.title);
        let root = root.titled(self.title, (FONT, size)).map_err(pe)?;
        let areas = root.split_evenly((2, 2));
        // The real x values become the tick positions (labelled with their real values).
        let mut ticks: Vec<f64> = self
            .panels
            .iter()
            .flat_map(|p| p.2.iter().flat_map(|s| s.1.iter().map(|q| q.0)))
            .filter(|x| x.is_finite())
            .collect();
        ticks.sort_by(f64::total_cmp);
        ticks.dedup();
        let tt: Vec<f64> = ticks.iter().map(|&x| self.tx(x)).collect();
        let span = finite_range(tt.iter().copied())
            .map(|(a, b)| b - a)
            .filter(|s| *s > 0.0)
            .unwrap_or(1.0);
        let xr = padded(finite_range(tt.iter().copied()), 0.06);
        for (area, (ptitle, ylabel, series)) in areas.iter().zip(self.panels) {
            let k = series.len();
            let dodge = |i: usize| (i as f64 - (k as f64 - 1.0) / 2.0) * 0.01 * span;
            let pts: Vec<(f64, f64)> = series
                .iter()
                .enumerate()
                .flat_map(|(i, s)| {
                    s.1.iter().flat_map(move |p| {
                        let x = self.tx(p.0) + dodge(i);
                        [(x, p.1), (x, p.2), (x, p.3)]
                    })
                })
                .filter(|p| p.0.is_finite() && p.1.is_finite())
                .collect();
            let yr = padded(finite_range(pts.iter().map(|p| p.1)), 0.08);
            let keys = tt.clone();
            // Ticks closer than a label's width (a 15-value β sweep on a symlog axis)
            // would overprint: their labels are then drawn upright (rotated 90°).
            let (aw, _) = area.dim_in_pixel();
            let min_gap = tt
                .windows(2)
                .map(|w| (w[1] - w[0]) / (xr.1 - xr.0) * f64::from(aw.saturating_sub(100)))
                .fold(f64::INFINITY, f64::min);
            let upright = min_gap < 48.0;
            let mut chart = ChartBuilder::on(area)
                .caption(ptitle, (FONT, caption_size(area, ptitle).min(18)))
                .margin(10)
                .margin_right(24)
                .x_label_area_size(if upright { 80 } else { 46 })
                .y_label_area_size(70)
                .build_cartesian_2d(KeyTicks::new(xr.0..xr.1, keys), yr.0..yr.1)
                .map_err(pe)?;
            let c = self.symlog;
            chart
                .configure_mesh()
                .x_desc(self.xlabel)
                .y_desc(ylabel.as_str())
                .label_style((FONT, 14))
                .x_label_style(if upright {
                    (FONT, 13).into_font().transform(FontTransform::Rotate270)
                } else {
                    (FONT, 14).into_font()
                })
                .axis_desc_style((FONT, 16))
                .light_line_style(RGBColor(246, 246, 246))
                .bold_line_style(RGBColor(220, 220, 220))
                .x_label_formatter(&|v: &f64| match c {
                    Some(c) => fmt_tick(symlog_inv(*v, c)),
                    None => fmt_tick(*v),
                })
                .y_labels(6)
                .y_label_formatter(&|v: &f64| fmt_tick(*v))
                .draw()
                .map_err(pe)?;
            for (i, (label, data)) in series.iter().enumerate() {
                let col = series_color(i);
                let d = dodge(i);
                let mut sorted: Vec<ParamPoint> = data.clone();
                sorted.sort_by(|a, b| a.0.total_cmp(&b.0));
                for &(x, _, lo, hi) in &sorted {
                    if !(x.is_finite() && lo.is_finite() && hi.is_finite()) {
                        continue;
                    }
                    let x = self.tx(x) + d;
                    chart
                        .draw_series([
                            EmptyElement::at((x, lo))
                                + PathElement::new(vec![(-4, 0), (4, 0)], col.stroke_width(2)),
                            EmptyElement::at((x, hi))
                                + PathElement::new(vec![(-4, 0), (4, 0)], col.stroke_width(2)),
                        ])
                        .map_err(pe)?;
                    chart
                        .draw_series(std::iter::once(PathElement::new(
                            vec![(x, lo), (x, hi)],
                            col.stroke_width(2),
                        )))
                        .map_err(pe)?;
                }
                let line: Vec<(f64, f64)> =
                    sorted.iter().map(|p| (self.tx(p.0) + d, p.1)).collect();
                let mut first = true;
                for run in finite_runs(line.iter().copied()) {
                    let ann = chart
                        .draw_series(LineSeries::new(run.iter().copied(), col.stroke_width(2)))
                        .map_err(pe)?;
                    if first {
                        ann.label(label.clone()).legend(move |(x, y)| {
                            EmptyElement::at((x, y))
                                + PathElement::new(vec![(0, 0), (22, 0)], col.stroke_width(2))
                                + Circle::new((11, 0), 4, col.filled())
                        });
                        first = false;
                    }
                    chart
                        .draw_series(run.iter().map(|&p| Circle::new(p, 4, col.filled())))
                        .map_err(pe)?;
                }
            }
            if !series.is_empty() {
                let xr_t = (xr.0, xr.1);
                chart
                    .configure_series_labels()
                    .position(legend_corner(&pts, xr_t, yr))
                    .margin(8)
                    .legend_area_size(30)
                    .label_font((FONT, 14))
                    .background_style(WHITE.mix(0.85))
                    .border_style(RGBColor(160, 160, 160))
                    .draw()
                    .map_err(pe)?;
            }
        }
        Ok(())
    }
}

/// Size of the 2 × 2 axis figure.
pub const AXIS_SIZE: (u32, u32) = (1300, 940);

/// Up to four panels (e.g. 0.05-quantile, CVaR, count below threshold, CE)
/// of a statistic against a numeric axis: markers with vertical 95% CI
/// bars, joined per series, series dodged horizontally. Ticks sit at the
/// axis values present and are labelled with their real values; with
/// `symlog = Some(c)` x is drawn on a symmetric-log scale (linear within
/// `±c`), for axes with both signs such as β.
pub fn fig_vs_axis(
    path_stem: &Path,
    panels: &[AxisPanel],
    xlabel: &str,
    title: &str,
    symlog: Option<f64>,
) -> Result<()> {
    let fig = VsAxisFig {
        panels,
        xlabel,
        title,
        symlog,
    };
    render_both(path_stem, AXIS_SIZE, &fig).map(|_| ())
}

// ---------------------------------------------------------------------------
// 6. Heatmap of paired differences
// ---------------------------------------------------------------------------

/// One heatmap cell: the paired difference and whether its CI excludes 0.
pub type HeatCell = Option<(f64, bool)>;

/// Diverging colour for `v` in `[-vmax, vmax]`: red below 0, white at 0,
/// blue above (ColorBrewer RdBu end points).
pub fn diverging_color(v: f64, vmax: f64) -> RGBColor {
    let t = if vmax > 0.0 {
        (v / vmax).clamp(-1.0, 1.0)
    } else {
        0.0
    };
    let (w, end) = if t >= 0.0 {
        ((247.0, 247.0, 247.0), (33.0, 102.0, 172.0))
    } else {
        ((247.0, 247.0, 247.0), (178.0, 24.0, 43.0))
    };
    let a = t.abs();
    let mix = |x: f64, y: f64| (x + (y - x) * a).round() as u8;
    RGBColor(mix(w.0, end.0), mix(w.1, end.1), mix(w.2, end.2))
}

struct HeatmapFig<'a> {
    xlabels: &'a [String],
    ylabels: &'a [String],
    /// `cells[y][x]`.
    cells: &'a [Vec<HeatCell>],
    xlabel: &'a str,
    ylabel: &'a str,
    title: &'a str,
    cbar: &'a str,
}

impl Figure for HeatmapFig<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let size = caption_size(root, self.title);
        let root = root.titled(self.title, (FONT, size)).map_err(pe)?;
        let (w, _) = root.dim_in_pixel();
        let (main, bar) = root.split_horizontally(w.saturating_sub(170));
        let nx = self.xlabels.len().max(1);
        let ny = self.ylabels.len().max(1);
        let vmax = self
            .cells
            .iter()
            .flatten()
            .flatten()
            .map(|c| c.0.abs())
            .filter(|v| v.is_finite())
            .fold(0.0f64, f64::max);
        let vmax = if vmax > 0.0 { vmax } else { 1.0 };
        let xk: Vec<f64> = (0..nx).map(|i| i as f64 + 0.5).collect();
        let yk: Vec<f64> = (0..ny).map(|i| i as f64 + 0.5).collect();
        // Room for the longest row label ("12 (L = 0.8 length_only)") and the axis title.
        let longest = self
            .ylabels
            .iter()
            .map(|l| l.chars().count())
            .max()
            .unwrap_or(0);
        let ylab_w = if longest > 14 {
            36 + (longest as u32) * 8
        } else {
            90
        };
        let mut chart = ChartBuilder::on(&main)
            .margin(12)
            .x_label_area_size(52)
            .y_label_area_size(ylab_w)
            .build_cartesian_2d(
                KeyTicks::new(0.0..nx as f64, xk),
                KeyTicks::new(0.0..ny as f64, yk),
            )
            .map_err(pe)?;
        let xl = self.xlabels;
        let yl = self.ylabels;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc(self.xlabel)
            .y_desc(self.ylabel)
            .label_style((FONT, 14))
            .axis_desc_style((FONT, 16))
            .x_label_formatter(&|v: &f64| {
                xl.get(v.floor().max(0.0) as usize)
                    .cloned()
                    .unwrap_or_default()
            })
            .y_label_formatter(&|v: &f64| {
                yl.get(v.floor().max(0.0) as usize)
                    .cloned()
                    .unwrap_or_default()
            })
            .draw()
            .map_err(pe)?;
        for (yi, row) in self.cells.iter().enumerate() {
            for (xi, cell) in row.iter().enumerate() {
                let (x0, y0) = (xi as f64, yi as f64);
                let rect = [(x0 + 0.02, y0 + 0.02), (x0 + 0.98, y0 + 0.98)];
                match cell {
                    Some((v, sig)) if v.is_finite() => {
                        chart
                            .draw_series(std::iter::once(Rectangle::new(
                                rect,
                                diverging_color(*v, vmax).filled(),
                            )))
                            .map_err(pe)?;
                        if *sig {
                            chart
                                .draw_series(std::iter::once(Rectangle::new(
                                    rect,
                                    BLACK.stroke_width(3),
                                )))
                                .map_err(pe)?;
                        }
                        let text = format!("{}{}", fmt_fixed1(*v), if *sig { "*" } else { "" });
                        let col = if v.abs() > 0.6 * vmax { WHITE } else { BLACK };
                        chart
                            .draw_series(std::iter::once(Text::new(
                                text,
                                (x0 + 0.5, y0 + 0.5),
                                (FONT, 14).into_font().color(&col).pos(
                                    plotters::style::text_anchor::Pos::new(
                                        plotters::style::text_anchor::HPos::Center,
                                        plotters::style::text_anchor::VPos::Center,
                                    ),
                                ),
                            )))
                            .map_err(pe)?;
                    }
                    _ => {
                        chart
                            .draw_series(std::iter::once(Rectangle::new(
                                rect,
                                RGBColor(225, 225, 225).filled(),
                            )))
                            .map_err(pe)?;
                    }
                }
            }
        }
        // Colour bar.
        let mut cb = ChartBuilder::on(&bar)
            .margin(12)
            .margin_top(20)
            .x_label_area_size(52)
            .y_label_area_size(0)
            .right_y_label_area_size(100)
            .build_cartesian_2d(0.0..1.0, -vmax..vmax)
            .map_err(pe)?
            .set_secondary_coord(0.0..1.0, -vmax..vmax);
        cb.configure_mesh()
            .disable_mesh()
            .disable_x_axis()
            .disable_y_axis()
            .draw()
            .map_err(pe)?;
        cb.configure_secondary_axes()
            .y_desc(self.cbar)
            .label_style((FONT, 13))
            .axis_desc_style((FONT, 14))
            .y_labels(7)
            .y_label_formatter(&|v: &f64| fmt_tick(*v))
            .draw()
            .map_err(pe)?;
        let steps = 100;
        cb.draw_series((0..steps).map(|i| {
            let a = -vmax + 2.0 * vmax * i as f64 / steps as f64;
            let b = -vmax + 2.0 * vmax * (i + 1) as f64 / steps as f64;
            Rectangle::new(
                [(0.0, a), (1.0, b)],
                diverging_color(0.5 * (a + b), vmax).filled(),
            )
        }))
        .map_err(pe)?;
        Ok(())
    }
}

/// One decimal (trimmed `-0.0` → `0.0`).
fn fmt_fixed1(v: f64) -> String {
    let s = format!("{v:.1}");
    if s == "-0.0" {
        "0.0".into()
    } else {
        s
    }
}

/// Size of the heatmap.
pub const HEATMAP_SIZE: (u32, u32) = (1100, 640);

/// Heatmap of paired differences: `cells[y][x]` coloured on a diverging map
/// centred on 0 (symmetric range ±max|Δ|, red < 0 < blue), printed with one
/// decimal; cells whose CI excludes 0 get a bold black border and an
/// asterisk; missing cells are grey. A colour bar labelled `cbar` sits on the
/// right.
#[allow(clippy::too_many_arguments)]
pub fn fig_heatmap(
    path_stem: &Path,
    xlabels: &[String],
    ylabels: &[String],
    cells: &[Vec<HeatCell>],
    xlabel: &str,
    ylabel: &str,
    title: &str,
    cbar: &str,
) -> Result<()> {
    let fig = HeatmapFig {
        xlabels,
        ylabels,
        cells,
        xlabel,
        ylabel,
        title,
        cbar,
    };
    render_both(path_stem, HEATMAP_SIZE, &fig).map(|_| ())
}
// ---------------------------------------------------------------------------
// Tests
// ---------------------------------------------------------------------------

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic pseudo-noise in [-1, 1].
    fn noise(i: usize, salt: u64) -> f64 {
        let mut z = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ salt.wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z ^= z >> 31;
        z = z.wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 29;
        (z >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }

    fn labels() -> [String; 3] {
        [
            "β = −0.01".to_string(),
            "β = 0".to_string(),
            "β = +0.01".to_string(),
        ]
    }

    fn synthetic_moving() -> (Vec<Band>, Vec<(String, Vec<f64>)>) {
        let n = 481;
        let mut bands = Vec::new();
        let mut one = Vec::new();
        for (k, label) in labels().into_iter().enumerate() {
            let base = [60.0, 90.0, 120.0][k];
            let x: Vec<f64> = (0..n).map(|i| (i + 20) as f64).collect();
            let median: Vec<f64> = (0..n)
                .map(|i| {
                    base + 30.0 * (i as f64 / 90.0 + k as f64).sin() + 4.0 * noise(i, k as u64)
                })
                .collect();
            let lo = median
                .iter()
                .enumerate()
                .map(|(i, m)| m - 12.0 - 3.0 * noise(i, 10 + k as u64).abs())
                .collect();
            let hi = median
                .iter()
                .enumerate()
                .map(|(i, m)| m + 12.0 + 3.0 * noise(i, 20 + k as u64).abs())
                .collect();
            let seed: Vec<f64> = median
                .iter()
                .enumerate()
                .map(|(i, m)| m + 25.0 * noise(i, 30 + k as u64))
                .collect();
            one.push((label.clone(), seed));
            bands.push(Band {
                label,
                x,
                median,
                lo,
                hi,
            });
        }
        (bands, one)
    }

    fn synthetic_training() -> Vec<Band> {
        let n = 1000;
        labels()
            .into_iter()
            .enumerate()
            .map(|(k, label)| {
                let x: Vec<f64> = (1..=n).map(|i| i as f64).collect();
                let rate = [250.0, 180.0, 140.0][k];
                let median: Vec<f64> = (0..n)
                    .map(|i| {
                        10.0 + 180.0 * (1.0 - (-(i as f64) / rate).exp()) + 5.0 * noise(i, k as u64)
                    })
                    .collect();
                let lo = median.iter().map(|m| m - 15.0).collect();
                let hi = median.iter().map(|m| (m + 15.0f64).min(200.0)).collect();
                Band {
                    label,
                    x,
                    median,
                    lo,
                    hi,
                }
            })
            .collect()
    }

    fn synthetic_ecdfs() -> Vec<(String, Vec<(f64, f64)>)> {
        labels()
            .into_iter()
            .enumerate()
            .map(|(k, label)| {
                // Returns 1..200 with a fat lower tail that shrinks with k.
                let n = 50_000;
                let xs: Vec<f64> = (0..n)
                    .map(|i| {
                        let u = (noise(i, 100 + k as u64) + 1.0) / 2.0;
                        let v = 200.0 * u.powf(0.08 + 0.06 * k as f64);
                        v.ceil().clamp(1.0, 200.0)
                    })
                    .collect();
                let med = super::super::stats::median(&xs);
                let e = super::super::stats::ecdf(&xs)
                    .into_iter()
                    .filter(|p| p.0 < med)
                    .collect();
                (label, e)
            })
            .collect()
    }

    fn synthetic_vs_param() -> Vec<ParamSeries> {
        labels()
            .into_iter()
            .enumerate()
            .map(|(k, label)| {
                let pts = [0.25, 0.5, 0.75, 1.0, 1.5, 2.0]
                    .iter()
                    .enumerate()
                    .map(|(j, &len)| {
                        let p = 150.0 - 40.0 * len + 15.0 * k as f64 + 5.0 * noise(j, k as u64);
                        let w = 8.0 + 4.0 * noise(j, 50 + k as u64).abs();
                        if k == 1 && j == 2 {
                            (len, f64::NAN, f64::NAN, f64::NAN) // skipped point
                        } else {
                            (len, p, p - w, p + w)
                        }
                    })
                    .collect();
                (label, pts)
            })
            .collect()
    }

    fn check(stem: &Path) {
        let png = with_suffix(stem, "png");
        let svg = with_suffix(stem, "svg");
        let png_len = std::fs::metadata(&png).expect("png written").len();
        assert!(
            png_len > 5 * 1024,
            "{} is only {png_len} bytes",
            png.display()
        );
        let svg_text = std::fs::read_to_string(&svg).expect("svg written");
        assert!(svg_text.contains("<svg"), "{} is not an SVG", svg.display());
        assert!(svg_text.contains("<text"), "{} has no text", svg.display());
        // Keep copies for eyeballing when asked to.
        if let Ok(dir) = std::env::var("RSEM_PLOT_SAMPLES") {
            std::fs::create_dir_all(&dir).unwrap();
            let name = stem.file_name().unwrap().to_string_lossy().to_string();
            std::fs::copy(&png, Path::new(&dir).join(format!("{name}.png"))).unwrap();
            std::fs::copy(&svg, Path::new(&dir).join(format!("{name}.svg"))).unwrap();
        }
    }

    #[test]
    fn tick_formatting() {
        assert_eq!(fmt_tick(150.0), "150");
        assert_eq!(fmt_tick(0.0), "0");
        assert_eq!(fmt_tick(-0.0), "0");
        assert_eq!(fmt_tick(0.25), "0.25");
        assert_eq!(fmt_tick(1.5), "1.5");
        assert_eq!(fmt_tick(-0.01), "-0.01");
        assert_eq!(fmt_tick(0.30000000000000004), "0.3");
        assert_eq!(fmt_tick(12.25), "12.25");
        assert_eq!(fmt_tick(2.5e-5), "0.000025");
        assert_eq!(fmt_log_tick(1.0), "10⁰");
        assert_eq!(fmt_log_tick(1e-4), "10⁻⁴");
        assert_eq!(fmt_log_tick(100.0), "10²");
        assert_eq!(fmt_log_tick(0.5), "0.5");
    }

    #[test]
    fn suffix_keeps_dots() {
        assert_eq!(
            with_suffix(Path::new("out/q_beta0.01"), "png"),
            PathBuf::from("out/q_beta0.01.png")
        );
    }

    #[test]
    fn font_registers() {
        ensure_font().unwrap();
        ensure_font().unwrap();
    }

    #[test]
    fn renders_moving_quantile() {
        let dir = tempfile::tempdir().unwrap();
        let (bands, one) = synthetic_moving();
        let stem = dir.path().join("moving_quantile");
        fig_moving_quantile(
            &stem,
            &bands,
            &one,
            "Moving-window 0.05-quantile of test returns (window 20)",
            "0.05-quantile of return",
        )
        .unwrap();
        check(&stem);
    }

    #[test]
    fn renders_lower_tail() {
        let dir = tempfile::tempdir().unwrap();
        let stem = dir.path().join("lower_tail");
        fig_lower_tail(
            &stem,
            &synthetic_ecdfs(),
            "Lower tail of test returns",
            "return",
            "P(R ≤ x)",
        )
        .unwrap();
        check(&stem);
    }

    #[test]
    fn renders_training() {
        let dir = tempfile::tempdir().unwrap();
        let stem = dir.path().join("training");
        fig_training(
            &stem,
            &synthetic_training(),
            "Training return (mean over seeds, 95% CI)",
            "episode",
            "return",
        )
        .unwrap();
        check(&stem);
    }

    #[test]
    fn renders_vs_param() {
        let dir = tempfile::tempdir().unwrap();
        let stem = dir.path().join("vs_pole_length");
        fig_vs_param(
            &stem,
            &synthetic_vs_param(),
            "pole length",
            "0.05-quantile of test return",
            "Tail quantile vs pole length",
        )
        .unwrap();
        check(&stem);
    }

    #[test]
    fn empty_and_nan_inputs_do_not_panic() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path();
        fig_moving_quantile(&p.join("a"), &[], &[], "empty", "y").unwrap();
        let nan_band = Band {
            label: "nan".into(),
            x: vec![1.0, 2.0, 3.0, 4.0],
            median: vec![f64::NAN, 2.0, f64::NAN, 3.0],
            lo: vec![0.0, 1.0, 1.0, f64::NAN],
            hi: vec![1.0, 3.0, 3.0, 4.0],
        };
        let all_nan = Band {
            label: "all nan".into(),
            x: vec![1.0, 2.0],
            median: vec![f64::NAN; 2],
            lo: vec![f64::NAN; 2],
            hi: vec![f64::NAN; 2],
        };
        let ragged = Band {
            label: "ragged".into(),
            x: vec![1.0, 2.0, 3.0],
            median: vec![1.0],
            lo: vec![],
            hi: vec![2.0],
        };
        let bands = [nan_band, all_nan, ragged];
        fig_moving_quantile(
            &p.join("b"),
            &bands,
            &[("nan".into(), vec![f64::NAN, 1.0, 2.0])],
            "nan",
            "y",
        )
        .unwrap();
        fig_training(&p.join("c"), &bands, "t", "x", "y").unwrap();
        fig_training(&p.join("c2"), &[], "t", "x", "y").unwrap();
        fig_lower_tail(&p.join("d"), &[], "t", "x", "y").unwrap();
        fig_lower_tail(
            &p.join("e"),
            &[
                (
                    "z".into(),
                    vec![(1.0, 0.0), (f64::NAN, 0.1), (2.0, f64::NAN)],
                ),
                ("one".into(), vec![(3.0, 0.5)]),
            ],
            "t",
            "x",
            "y",
        )
        .unwrap();
        fig_vs_param(&p.join("f"), &[], "x", "y", "t").unwrap();
        fig_vs_param(
            &p.join("g"),
            &[(
                "n".into(),
                vec![(f64::NAN, 1.0, 0.0, 2.0), (1.0, f64::NAN, 0.0, 1.0)],
            )],
            "x",
            "y",
            "t",
        )
        .unwrap();
        fig_vs_param(
            &p.join("h"),
            &[("single".into(), vec![(1.0, 5.0, 4.0, 6.0)])],
            "x",
            "y",
            "t",
        )
        .unwrap();
        // Counts (> 1) on the log axis.
        fig_lower_tail(
            &p.join("i"),
            &[("counts".into(), vec![(1.0, 1.0), (5.0, 40.0), (9.0, 250.0)])],
            "t",
            "x",
            "count",
        )
        .unwrap();
        for s in ["a", "b", "c", "c2", "d", "e", "f", "g", "h", "i"] {
            assert!(with_suffix(&p.join(s), "png").exists());
            assert!(with_suffix(&p.join(s), "svg").exists());
        }
    }
}
