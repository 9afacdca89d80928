//! The figures of the report, one function per kind, and how their files are named.
//!
//! Figures (each as PNG and SVG, drawn with [`super::plot`]):
//!
//! 1. `fig-quantile` — replica of the paper's Fig. 2: the moving-window
//!    σ-quantile of the test returns against the test-run index (x = index of
//!    the last test episode in the window, 1-based), one series per β: the
//!    **median across seeds** (thick) with a **95 % percentile-bootstrap band
//!    of that median** (seeds resampled), and the curve of the run with the
//!    smallest seed drawn thin. When runs have different numbers of test
//!    episodes the curves are cut to the shortest.
//! 2. `fig-tail` — ECDF `P̂(R ≤ x)` of the test returns pooled over the seeds
//!    of a group, for the returns below the pooled median, log y.
//! 3. `fig-training` — training return per episode: each run's curve is first
//!    smoothed with a trailing moving average over [`TRAIN_SMOOTH`] episodes
//!    (full windows only; x = last episode of the window, so the curve starts
//!    at episode 20), then the mean across seeds is drawn with a 95 %
//!    percentile-bootstrap band (seeds resampled). Both are evaluated on
//!    every `ceil(n/250)`-th smoothed episode (at most [`TRAIN_POINTS`]) plus
//!    the last one, to bound the bootstrap cost.
//! 4. `fig-vs-model` (only with several test models) — mean σ-quantile across
//!    seeds with its bootstrap CI (the `quantile` column of the summary)
//!    against the test model's pole half-length (or the one physics parameter
//!    that varies; the model index if several vary), one series per β.
//!
//! Series are the β values in ascending order (colours: [`super::plot`]'s
//! palette by position); without β among the grouping axes every group is a
//! series. One figure is drawn per combination of the other grouping axes
//! (and per test model for figures 1–2), with the combination as a file-name
//! suffix, e.g. `fig-quantile_baseline-none_model-1.png`.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Result;
use rayon::prelude::*;

use super::aggregate::{GroupRow, Paired};
use super::group::{Group, Grouping};
use super::load::{AxisValue, Dataset, ModelInfo, MODEL_PARAMS};
use super::number::fmt_plain;
use super::options::{ReportOptions, AUTO_AXIS_MIN, LEVEL};
use super::plot::{self, Band, ParamSeries};
use super::seed::derive_seed;
use super::statistic::{stat_index, Stat, QUANTILE};
use super::stats::{self, uniform_index};
use super::worst::Worst;

/// Moving-average length (episodes) used to smooth training curves.
pub const TRAIN_SMOOTH: usize = 20;
/// Maximum number of evenly spaced episodes at which the training band is
/// evaluated (plus the last episode).
pub const TRAIN_POINTS: usize = 250;

/// A figure written by [`figures`].
#[derive(Debug, Clone)]
pub struct FigureFile {
    /// `fig-quantile`, `fig-tail`, `fig-training` or `fig-vs-model`.
    pub kind: &'static str,
    /// Facet description (empty without facets), e.g. `baseline = none`.
    pub facet: String,
    pub png: PathBuf,
    pub svg: PathBuf,
}

/// A facet: values of the non-β grouping axes, and the model if faceted by
/// it.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
struct Facet {
    axes: Vec<(String, AxisValue)>,
    model: Option<u32>,
}

fn sanitize(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '.' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Longest decimal form of a float kept as it is in a file name (`0.003`, `14.5`,
/// `1000000`); a longer one is written in exponent form.
const MAX_DECIMAL_NAME: usize = 12;

/// A value as it appears in a file name: as written in the report (`lr-0.003`), except a
/// float whose decimal form is long (`1e-300` written out has over 300 digits), which is
/// written in exponent form.
fn name_value(v: &AxisValue) -> String {
    let s = v.to_string();
    match v {
        AxisValue::Float(x) if s.len() > MAX_DECIMAL_NAME => format!("{x:e}"),
        _ => s,
    }
}

/// Longest figure file stem (bytes): with `.png`/`.svg` it stays below the 255 bytes a
/// file name may have on common file systems, whatever the axes and their values.
const MAX_STEM: usize = 200;

/// `name`, or where it is longer than [`MAX_STEM`] its start and a hash of the whole
/// name (distinct facets keep distinct names; the report lists each file's facet).
fn bounded_stem(name: String) -> String {
    if name.len() <= MAX_STEM {
        return name;
    }
    let mut h = twox_hash::XxHash64::with_seed(0);
    std::hash::Hasher::write(&mut h, name.as_bytes());
    let tag = format!("_{:016x}", std::hash::Hasher::finish(&h));
    let mut cut = MAX_STEM - tag.len();
    while !name.is_char_boundary(cut) {
        cut -= 1;
    }
    format!("{}{tag}", &name[..cut])
}

impl Facet {
    fn suffix(&self) -> String {
        let mut s = String::new();
        for (a, v) in &self.axes {
            let _ = write!(s, "_{}-{}", sanitize(a), sanitize(&name_value(v)));
        }
        if let Some(m) = self.model {
            let _ = write!(s, "_model-{m}");
        }
        s
    }

    /// Compact form for figure titles: `baseline = none, model 1 (L = 1)`.
    fn short(&self, models: &[ModelInfo]) -> String {
        self.label(models, |m, l| format!("model {m} (L = {l})"))
    }

    fn describe(&self, models: &[ModelInfo]) -> String {
        self.label(models, |m, l| format!("model {m} (pole half-length {l})"))
    }

    /// `axis = value, …` plus the test model, named by `model(index, pole length)`.
    fn label(&self, models: &[ModelInfo], model: impl Fn(u32, String) -> String) -> String {
        let mut parts: Vec<String> = self
            .axes
            .iter()
            .map(|(a, v)| format!("{a} = {v}"))
            .collect();
        if let Some(m) = self.model {
            parts.push(match models.iter().find(|x| x.index == m) {
                Some(info) => model(m, info.length_label()),
                None => format!("model {m}"),
            });
        }
        parts.join(", ")
    }
}

fn facet_of(g: &Grouping, axes: &[AxisValue], model: Option<u32>) -> Facet {
    Facet {
        axes: g
            .axes
            .iter()
            .zip(axes)
            .enumerate()
            .filter(|(i, _)| g.beta_pos.is_some_and(|p| p != *i))
            .map(|(_, (a, v))| (a.clone(), v.clone()))
            .collect(),
        model,
    }
}

/// Format a β value with a typographic minus: `β = −0.01`.
fn beta_label(v: &AxisValue) -> String {
    format!("β = {}", v.to_string().replace('-', "−"))
}

/// Series label and sort key of a group within its facet.
fn series_of(g: &Grouping, axes: &[AxisValue], label: &str) -> (AxisValue, String) {
    match g.beta_pos {
        Some(p) => (axes[p].clone(), beta_label(&axes[p])),
        None => (AxisValue::Str(label.to_string()), label.to_string()),
    }
}

/// Pointwise median across curves with a percentile-bootstrap CI of the
/// median (seeds resampled).
///
/// Uses that the median of a resample depends only on the *ranks* drawn:
/// resampling seed indices uniformly and mapping them through the values'
/// sort order gives uniform ranks, so one set of `reps` rank draws serves
/// every x (the marginal bootstrap distribution at each x is exact).
/// Returns `(median, lo, hi)`; curves are cut to the shortest.
pub fn median_band(curves: &[&[f64]], reps: usize, seed: u64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let n = curves.len();
    let len = curves.iter().map(|c| c.len()).min().unwrap_or(0);
    if n == 0 || len == 0 {
        return (Vec::new(), Vec::new(), Vec::new());
    }
    let mut rng = stats::bootstrap_rng(seed);
    let mut draw = vec![0usize; n];
    let ranks: Vec<(usize, usize)> = (0..reps)
        .map(|_| {
            for d in draw.iter_mut() {
                *d = uniform_index(&mut rng, n);
            }
            draw.sort_unstable();
            (draw[(n - 1) / 2], draw[n / 2])
        })
        .collect();
    let lo_q = (1.0 - LEVEL) / 2.0;
    let hi_q = (1.0 + LEVEL) / 2.0;
    let cols: Vec<(f64, f64, f64)> = (0..len)
        .into_par_iter()
        .map(|x| {
            let mut col: Vec<f64> = curves.iter().map(|c| c[x]).collect();
            if col.iter().any(|v| v.is_nan()) {
                return (f64::NAN, f64::NAN, f64::NAN);
            }
            col.sort_unstable_by(f64::total_cmp);
            let med = stats::median(&col);
            if ranks.is_empty() {
                return (med, f64::NAN, f64::NAN);
            }
            let dist: Vec<f64> = ranks
                .iter()
                .map(|&(i, j)| 0.5 * (col[i] + col[j]))
                .collect();
            (
                med,
                stats::quantile_linear(&dist, lo_q),
                stats::quantile_linear(&dist, hi_q),
            )
        })
        .collect();
    (
        cols.iter().map(|c| c.0).collect(),
        cols.iter().map(|c| c.1).collect(),
        cols.iter().map(|c| c.2).collect(),
    )
}

/// Trailing moving average over full windows of `w` values: element `i` is
/// the mean of `xs[i ..= i + w − 1]` (so `n − w + 1` values; `w` is cut to
/// `n` for short inputs).
pub fn trailing_mean(xs: &[f32], w: usize) -> Vec<f64> {
    let w = w.min(xs.len()).max(1);
    if xs.is_empty() {
        return Vec::new();
    }
    let mut out = Vec::with_capacity(xs.len() + 1 - w);
    let mut sum: f64 = xs[..w].iter().map(|&v| f64::from(v)).sum();
    out.push(sum / w as f64);
    for i in w..xs.len() {
        sum += f64::from(xs[i]) - f64::from(xs[i - w]);
        out.push(sum / w as f64);
    }
    out
}

/// Indices `0, s, 2s, …` and the last one, with `s = ceil(n / max_points)`.
fn decimated(n: usize, max_points: usize) -> Vec<usize> {
    if n == 0 {
        return Vec::new();
    }
    let step = n.div_ceil(max_points).max(1);
    let mut idx: Vec<usize> = (0..n).step_by(step).collect();
    if *idx.last().unwrap() != n - 1 {
        idx.push(n - 1);
    }
    idx
}

/// Across-seed mean band of smoothed training curves; `x0` is the episode
/// number (1-based) of the first smoothed value.
///
/// Percentile bootstrap of the mean with the seed as unit: each replicate
/// draws one resample of seeds (as counts) that is applied to every episode
/// at once, so the cost is one dot product per (replicate, episode) instead
/// of one random draw per value.
fn training_band(
    curves: &[Vec<f64>],
    x0: usize,
    reps: usize,
    seed: u64,
) -> (Vec<f64>, Vec<Vec<f64>>) {
    let n = curves.len();
    let len = curves.iter().map(|c| c.len()).min().unwrap_or(0);
    let idx = decimated(len, TRAIN_POINTS);
    let x: Vec<f64> = idx.iter().map(|&i| (i + x0) as f64).collect();
    if n == 0 {
        return (x, vec![Vec::new(), Vec::new(), Vec::new()]);
    }
    let mut rng = stats::bootstrap_rng(seed);
    let mut counts = vec![0u32; reps * n];
    for rep in counts.chunks_mut(n) {
        for _ in 0..n {
            rep[uniform_index(&mut rng, n)] += 1;
        }
    }
    let (lo_q, hi_q) = ((1.0 - LEVEL) / 2.0, (1.0 + LEVEL) / 2.0);
    let cols: Vec<(f64, f64, f64)> = idx
        .par_iter()
        .map(|&i| {
            let v: Vec<f64> = curves.iter().map(|c| c[i]).collect();
            let point = stats::mean(&v);
            if reps == 0 {
                return (point, f64::NAN, f64::NAN);
            }
            let dist: Vec<f64> = counts
                .chunks(n)
                .map(|c| {
                    c.iter()
                        .zip(&v)
                        .map(|(&k, &x)| f64::from(k) * x)
                        .sum::<f64>()
                        / n as f64
                })
                .collect();
            (
                point,
                stats::quantile_linear(&dist, lo_q),
                stats::quantile_linear(&dist, hi_q),
            )
        })
        .collect();
    (
        x,
        vec![
            cols.iter().map(|c| c.0).collect(),
            cols.iter().map(|c| c.1).collect(),
            cols.iter().map(|c| c.2).collect(),
        ],
    )
}

/// The physics parameter that varies across models: `(column, label)` and
/// the value getter; `None` → use the model index.
pub fn varying_param(models: &[ModelInfo]) -> Option<usize> {
    let varying: Vec<usize> = (0..4)
        .filter(|&p| {
            let first = models[0].params()[p];
            models.iter().any(|m| m.params()[p] != first)
        })
        .collect();
    match varying.as_slice() {
        [p] => Some(*p),
        _ => None,
    }
}

pub fn param_label(p: Option<usize>) -> String {
    match p {
        Some(0) => "pole half-length (model_length)".into(),
        Some(i) => format!("model_{}", MODEL_PARAMS[i]),
        None => "test model index".into(),
    }
}

/// Append ` — facet` to a title.
fn titled(base: &str, facet: &str) -> String {
    if facet.is_empty() {
        base.to_string()
    } else {
        format!("{base} — {facet}")
    }
}

/// What every figure is drawn from.
pub struct FigureInput<'a> {
    pub ds: &'a Dataset,
    pub g: &'a Grouping,
    pub groups: &'a [Group],
    pub rows: &'a [GroupRow],
    pub opts: &'a ReportOptions,
    pub stats_list: &'a [Stat],
    pub worst: Option<&'a Worst>,
}

impl FigureInput<'_> {
    /// ` (steps)` after a return's axis label, or nothing for a unitless return.
    fn unit(&self) -> String {
        let unit = self.ds.return_unit();
        if unit.is_empty() {
            String::new()
        } else {
            format!(" ({unit})")
        }
    }

    /// Indices of `gs` in series order (ascending β, else by label).
    fn sorted_series(&self, gs: &[&Group]) -> Vec<usize> {
        let g = self.g;
        let mut idx: Vec<usize> = (0..gs.len()).collect();
        idx.sort_by(|&a, &b| {
            series_of(g, &gs[a].key.axes, &gs[a].label)
                .0
                .cmp(&series_of(g, &gs[b].key.axes, &gs[b].label).0)
        });
        idx
    }
}

/// The figures written so far, and where each goes.
struct Written<'a> {
    out_dir: &'a Path,
    files: Vec<FigureFile>,
}

impl Written<'_> {
    /// Record a figure of `kind` for `facet`: its file stem (without extension) and its
    /// short facet description for the title.
    fn push(
        &mut self,
        kind: &'static str,
        facet: &Facet,
        models: &[ModelInfo],
    ) -> (PathBuf, String) {
        let out_dir = self.out_dir;
        // The stem may contain dots (e.g. `_alpha-0.01`): append the extension
        // to the stem text, as plot.rs does, instead of `with_extension`.
        let name = bounded_stem(format!("{kind}{}", facet.suffix()));
        let desc = facet.describe(models);
        self.files.push(FigureFile {
            kind,
            facet: desc.clone(),
            png: out_dir.join(format!("{name}.png")),
            svg: out_dir.join(format!("{name}.svg")),
        });
        (out_dir.join(name), facet.short(models))
    }
}

/// Groups by facet of the per-model figures (moving quantile, tail).
type PerModel<'a> = BTreeMap<Facet, Vec<&'a Group>>;
/// Groups by model-free facet and then by key (training curves: a run's curve is the
/// same under every test model).
type ModelFree<'a> = BTreeMap<Facet, BTreeMap<Vec<AxisValue>, Vec<&'a Group>>>;

/// Draw all figures into `out_dir`, in kind order (those `--skip-figures` leaves out
/// and those the dataset has no data for are skipped).
pub fn figures(input: &FigureInput, out_dir: &Path) -> Result<Vec<FigureFile>> {
    plot::ensure_font()?;
    let (ds, g, opts) = (input.ds, input.g, input.opts);
    let mut out = Written {
        out_dir,
        files: Vec::new(),
    };
    let mut per_model: PerModel = BTreeMap::new();
    let mut model_free: ModelFree = BTreeMap::new();
    for grp in input.groups {
        per_model
            .entry(facet_of(g, &grp.key.axes, grp.key.model))
            .or_default()
            .push(grp);
        model_free
            .entry(facet_of(g, &grp.key.axes, None))
            .or_default()
            .entry(grp.key.axes.clone())
            .or_default()
            .push(grp);
    }
    if opts.draws("quantile") {
        fig_quantile(input, &per_model, &mut out)?;
    }
    if opts.draws("tail") {
        fig_tail(input, &per_model, &mut out)?;
    }
    if ds.has_train_curves && opts.draws("training") {
        fig_training(input, &model_free, &mut out)?;
    }
    if g.by_model && ds.models.len() > 1 && opts.draws("vs-model") {
        fig_vs_model(input, &mut out)?;
    }
    if let Some(xpos) = axis_figure_axis(g, input.groups, opts).filter(|_| opts.draws("axis")) {
        fig_axis(input, xpos, &mut out)?;
    }
    if let Some(hm) = heatmap_layout(g, input.rows, &ds.models).filter(|_| opts.draws("heatmap")) {
        fig_heatmaps(input, &hm, &mut out)?;
    }
    Ok(out.files)
}

/// 1. The moving σ-quantile per facet: median over seeds with its bootstrap band, and
///    the run with the smallest seed.
fn fig_quantile(input: &FigureInput, facets: &PerModel, out: &mut Written) -> Result<()> {
    let (ds, g, opts) = (input.ds, input.g, input.opts);
    let s = opts.sigma;
    let u = input.unit();
    for (facet, gs) in facets {
        let mut bands = Vec::new();
        let mut one_seed = Vec::new();
        for i in input.sorted_series(gs) {
            let grp = gs[i];
            let label = series_of(g, &grp.key.axes, &grp.label).1;
            let curves: Vec<&[f64]> = grp.members.iter().map(|m| m.moving.as_slice()).collect();
            let seed = derive_seed(
                opts.bootstrap_seed,
                &format!("{} | fig-quantile", grp.label),
            );
            let (median, lo, hi) = median_band(&curves, opts.bootstrap_reps, seed);
            let x: Vec<f64> = (0..median.len())
                .map(|k| (k + opts.window) as f64)
                .collect();
            if let Some(m) = grp
                .members
                .iter()
                .min_by(|a, b| a.seed.cmp(&b.seed).then(a.run_id.cmp(&b.run_id)))
            {
                let mut c = m.moving.clone();
                c.truncate(median.len());
                one_seed.push((label.clone(), c));
            }
            bands.push(Band {
                label,
                x,
                median,
                lo,
                hi,
            });
        }
        let (stem, desc) = out.push("fig-quantile", facet, &ds.models);
        plot::fig_moving_quantile(
            &stem,
            &bands,
            &one_seed,
            &titled(
                &format!(
                    "Moving {s}-quantile of test returns (window {})",
                    opts.window
                ),
                &desc,
            ),
            &format!("{s}-quantile of test return{u}"),
        )?;
    }
    Ok(())
}

/// 2. The lower tail per facet: the ECDF of the returns pooled over seeds, below the
///    pooled median.
fn fig_tail(input: &FigureInput, facets: &PerModel, out: &mut Written) -> Result<()> {
    let (ds, g) = (input.ds, input.g);
    let u = input.unit();
    for (facet, gs) in facets {
        let mut ecdfs = Vec::new();
        for i in input.sorted_series(gs) {
            let grp = gs[i];
            let label = series_of(g, &grp.key.axes, &grp.label).1;
            let pooled: Vec<f64> = grp
                .members
                .iter()
                .flat_map(|m| match m.run {
                    Some(r) => ds.runs[r].test[m.test]
                        .1
                        .iter()
                        .map(|&v| f64::from(v))
                        .collect(),
                    None => vec![input.worst.map_or(f64::NAN, |w| w.of(m.run_id)); m.n],
                })
                .collect();
            let med = stats::median(&pooled);
            let pts: Vec<(f64, f64)> = stats::ecdf(&pooled)
                .into_iter()
                .filter(|p| p.0 < med)
                .collect();
            ecdfs.push((label, pts));
        }
        let (stem, desc) = out.push("fig-tail", facet, &ds.models);
        plot::fig_lower_tail(
            &stem,
            &ecdfs,
            &titled(
                "Lower tail of pooled test returns (below the median)",
                &desc,
            ),
            &format!("test return x{u}"),
            "P(R ≤ x) (fraction of test episodes)",
        )?;
    }
    Ok(())
}

/// 3. Training curves per model-free facet: smoothed per run, mean over seeds with its
///    bootstrap band.
fn fig_training(input: &FigureInput, facets: &ModelFree, out: &mut Written) -> Result<()> {
    let (ds, g, opts) = (input.ds, input.g, input.opts);
    let u = input.unit();
    for (facet, keyed) in facets {
        let mut entries: Vec<(AxisValue, String, &Vec<&Group>)> = keyed
            .values()
            .map(|gs| {
                let (k, l) = series_of(g, &gs[0].key.axes, &gs[0].label);
                (k, l, gs)
            })
            .collect();
        entries.sort_by(|a, b| a.0.cmp(&b.0));
        let mut bands = Vec::new();
        for (_, label, gs) in entries {
            let mut runs: Vec<usize> = gs
                .iter()
                .flat_map(|grp| grp.members.iter().filter_map(|m| m.run))
                .collect();
            runs.sort_unstable();
            runs.dedup();
            let raw: Vec<&Vec<f32>> = runs
                .iter()
                .map(|&r| &ds.runs[r].train)
                .filter(|t| !t.is_empty())
                .collect();
            let shortest = raw.iter().map(|t| t.len()).min().unwrap_or(0);
            let w = TRAIN_SMOOTH.min(shortest).max(1);
            let curves: Vec<Vec<f64>> = raw.iter().map(|t| trailing_mean(t, w)).collect();
            let tag = format!("{} | fig-training", keyed_label(g, &gs[0].key.axes));
            let seed = derive_seed(opts.bootstrap_seed, &tag);
            let (x, mut c) = training_band(&curves, w, opts.bootstrap_reps, seed);
            let hi = c.pop().unwrap();
            let lo = c.pop().unwrap();
            let median = c.pop().unwrap();
            bands.push(Band {
                label,
                x,
                median,
                lo,
                hi,
            });
        }
        let (stem, desc) = out.push("fig-training", facet, &ds.models);
        plot::fig_training(
            &stem,
            &bands,
            &titled(
                &format!("Training return (moving average of {TRAIN_SMOOTH} episodes)"),
                &desc,
            ),
            "training episode",
            &format!("training return{u} (mean over seeds, 95% CI)"),
        )?;
    }
    Ok(())
}

/// 4. The tail quantile against the test model, one line per series and convention.
fn fig_vs_model(input: &FigureInput, out: &mut Written) -> Result<()> {
    let (ds, g) = (input.ds, input.g);
    let s = input.opts.sigma;
    let u = input.unit();
    let param = varying_param(&ds.models);
    // One line per series and convention (a length_only model shares its length).
    let mut facets: BTreeMap<Facet, BTreeMap<(AxisValue, bool), ParamSeries>> = BTreeMap::new();
    for r in input.rows {
        let (Some(m), Some(info)) = (r.key.model, r.model) else {
            continue;
        };
        let (k, mut label) = series_of(g, &r.key.axes, &r.label);
        if info.length_only {
            label.push_str(", length_only");
        }
        let x = match param {
            Some(p) => info.params()[p],
            None => f64::from(m),
        };
        let q = &r.stats[QUANTILE];
        facets
            .entry(facet_of(g, &r.key.axes, None))
            .or_default()
            .entry((k, info.length_only))
            .or_insert_with(|| (label, Vec::new()))
            .1
            .push((x, q.point, q.lo, q.hi));
    }
    for (facet, series) in facets {
        let series: Vec<ParamSeries> = series.into_values().collect();
        let (stem, desc) = out.push("fig-vs-model", &facet, &ds.models);
        plot::fig_vs_param(
            &stem,
            &series,
            &param_label(param),
            &format!("{s}-quantile of test return{u}"),
            &titled(
                &format!("Tail {s}-quantile vs test model (mean over seeds, 95% CI)"),
                &desc,
            ),
        )?;
    }
    Ok(())
}

/// 5. Tail statistics (σ-quantile, CVaR, count below the threshold, CE) against the
///    numeric grouping axis at `xpos`, one panel each, one figure per test model.
fn fig_axis(input: &FigureInput, xpos: usize, out: &mut Written) -> Result<()> {
    let (ds, g, opts, stats_list) = (input.ds, input.g, input.opts, input.stats_list);
    let s = opts.sigma;
    let u = input.unit();
    let xname = g.axes[xpos].clone();
    let ce_idx = opts
        .ce_betas
        .first()
        .and_then(|b| stat_index(stats_list, &format!("ce_{}", fmt_plain(*b))))
        .or_else(|| stat_index(stats_list, "ce"));
    let ce_title = match opts.ce_betas.first() {
        Some(b) => format!("certainty equivalent at β = {}", fmt_plain(*b)),
        None => "certainty equivalent at the agent's β".to_string(),
    };
    let panels_def: Vec<(usize, String, String)> = [
        (
            Some(QUANTILE),
            format!("{s}-quantile of test return"),
            format!("{s}-quantile{u}"),
        ),
        (
            stat_index(stats_list, "cvar"),
            format!("CVaR_{s} (mean of worst {s}·n returns)"),
            format!("CVaR{u}"),
        ),
        (
            stat_index(stats_list, "count_below"),
            format!("test episodes with return < {}", fmt_plain(opts.threshold)),
            "episodes (count)".to_string(),
        ),
        (ce_idx, ce_title, format!("CE{u}")),
    ]
    .into_iter()
    .filter_map(|(i, t, y)| i.map(|i| (i, t, y)))
    .collect();
    let mut facets: BTreeMap<Option<u32>, Vec<&GroupRow>> = BTreeMap::new();
    for r in input.rows {
        facets.entry(r.key.model).or_default().push(r);
    }
    let xs: Vec<f64> = input
        .rows
        .iter()
        .filter_map(|r| r.key.axes[xpos].as_f64())
        .collect();
    let symlog = plot::symlog_threshold(&xs);
    for (model, rs) in facets {
        let mut panels = Vec::new();
        for (si, ptitle, ylabel) in &panels_def {
            let mut series: BTreeMap<Vec<AxisValue>, ParamSeries> = BTreeMap::new();
            for r in &rs {
                let other: Vec<AxisValue> = r
                    .key
                    .axes
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| *i != xpos)
                    .map(|(_, v)| v.clone())
                    .collect();
                let label = line_label(g, xpos, &other);
                let ci = &r.stats[*si];
                series
                    .entry(other)
                    .or_insert_with(|| (label, Vec::new()))
                    .1
                    .push((
                        r.key.axes[xpos].as_f64().unwrap_or(f64::NAN),
                        ci.point,
                        ci.lo,
                        ci.hi,
                    ));
            }
            panels.push((
                ptitle.clone(),
                ylabel.clone(),
                series.into_values().collect::<Vec<_>>(),
            ));
        }
        let facet = Facet {
            axes: vec![("x".to_string(), AxisValue::Str(xname.clone()))],
            model,
        };
        let (stem, desc) = out.push("fig-axis", &facet, &ds.models);
        let desc = desc.trim_start_matches("x = ").to_string();
        let model_desc = desc
            .split_once(", ")
            .map(|d| d.1.to_string())
            .unwrap_or_default();
        plot::fig_vs_axis(
            &stem,
            &panels,
            &axis_label(&xname, symlog.is_some()),
            &titled(
                &format!("Tail statistics vs {xname} (mean over seeds, 95% CI)"),
                &model_desc,
            ),
            symlog,
        )?;
    }
    Ok(())
}

/// 6. Heatmaps of the paired Δ vs β = 0 of the σ-quantile and of the first evaluation
///    CE, per facet of the layout.
fn fig_heatmaps(input: &FigureInput, hm: &HeatmapLayout, out: &mut Written) -> Result<()> {
    let (ds, opts, stats_list) = (input.ds, input.opts, input.stats_list);
    let s = opts.sigma;
    let u = input.unit();
    let ce_key = opts
        .ce_betas
        .first()
        .map(|b| format!("ce_{}", fmt_plain(*b)))
        .unwrap_or_else(|| "ce".to_string());
    let defs = [
        ("fig-heatmap-quantile", QUANTILE, format!("{s}-quantile")),
        (
            "fig-heatmap-ce",
            stat_index(stats_list, &ce_key).unwrap_or(usize::MAX),
            match opts.ce_betas.first() {
                Some(b) => format!("CE at β = {}", fmt_plain(*b)),
                None => "CE".to_string(),
            },
        ),
    ];
    for (kind, si, what) in defs {
        if si == usize::MAX {
            continue;
        }
        for (facet, cells) in hm.cells(input.rows, si) {
            let (stem, desc) = out.push(kind, &facet, &ds.models);
            plot::fig_heatmap(
                &stem,
                &hm.xlabels,
                &hm.ylabels,
                &cells,
                "β (risk parameter)",
                &hm.ylabel,
                &titled(
                    &format!("Paired Δ {what} vs β = 0 (mean over seeds; * = 95% CI excludes 0)"),
                    &desc,
                ),
                &format!("Δ {what}{u}, β − (β = 0)"),
            )?;
        }
    }
    Ok(())
}

/// The axis of the axis figure: `--x`, else β when it has at least
/// [`AUTO_AXIS_MIN`] values; its position in the grouping axes.
fn axis_figure_axis(g: &Grouping, groups: &[Group], opts: &ReportOptions) -> Option<usize> {
    match &opts.x_axis {
        Some(x) => g.axes.iter().position(|a| a == x),
        None => {
            let p = g.beta_pos?;
            let mut vals: Vec<&AxisValue> = groups.iter().map(|x| &x.key.axes[p]).collect();
            vals.sort();
            vals.dedup();
            (vals.len() >= AUTO_AXIS_MIN).then_some(p)
        }
    }
}

/// Axis label with units for a grid axis.
fn axis_label(name: &str, symlog: bool) -> String {
    let base = match name {
        "beta" => "β (risk parameter)".to_string(),
        "lr" => "learning rate α".to_string(),
        "m_steps" => "M-steps per EM iteration K".to_string(),
        "episodes_per_iter" => "episodes per EM iteration N".to_string(),
        "train_episodes" => "training episodes".to_string(),
        "hidden" => "hidden units".to_string(),
        other => other.to_string(),
    };
    if symlog {
        format!("{base}, symmetric-log scale")
    } else {
        base
    }
}

/// Series label of the axis figure: the non-x grouping axes.
fn line_label(g: &Grouping, xpos: usize, other: &[AxisValue]) -> String {
    let names: Vec<&String> = g
        .axes
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != xpos)
        .map(|(_, a)| a)
        .collect();
    if names.is_empty() {
        return "all runs".to_string();
    }
    names
        .iter()
        .zip(other)
        .map(|(a, v)| format!("{a} = {v}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Rows and columns of the Δ heatmaps: β ≠ 0 values (x) × the test model,
/// or else the first other grouping axis (y); facets are the remaining
/// grouping axes.
struct HeatmapLayout {
    betas: Vec<AxisValue>,
    xlabels: Vec<String>,
    /// y values: `Ok(model index)` or `Err(axis value)`.
    ys: Vec<Result<u32, AxisValue>>,
    ylabels: Vec<String>,
    ylabel: String,
    beta_pos: usize,
    /// Position of the y axis among the grouping axes (None = model).
    y_pos: Option<usize>,
    /// Facet axes: (position among the grouping axes, name).
    facet_axes: Vec<(usize, String)>,
}

fn heatmap_layout(g: &Grouping, rows: &[GroupRow], models: &[ModelInfo]) -> Option<HeatmapLayout> {
    let bp = g.beta_pos?;
    if !rows.iter().any(|r| matches!(r.paired, Paired::Diff { .. })) {
        return None;
    }
    let mut betas: Vec<AxisValue> = rows
        .iter()
        .map(|r| r.key.axes[bp].clone())
        .filter(|v| v.as_f64() != Some(0.0))
        .collect();
    betas.sort();
    betas.dedup();
    let (ys, ylabels, ylabel, y_pos) = if g.by_model && models.len() > 1 {
        (
            models.iter().map(|m| Ok(m.index)).collect::<Vec<_>>(),
            models
                .iter()
                .map(|m| format!("{} (L = {})", m.index, m.length_label()))
                .collect(),
            "test model (pole half-length L)".to_string(),
            None,
        )
    } else {
        let yp = (0..g.axes.len()).find(|&i| {
            i != bp && {
                let mut v: Vec<&AxisValue> = rows.iter().map(|r| &r.key.axes[i]).collect();
                v.sort();
                v.dedup();
                v.len() > 1
            }
        })?;
        let mut v: Vec<AxisValue> = rows.iter().map(|r| r.key.axes[yp].clone()).collect();
        v.sort();
        v.dedup();
        (
            v.iter().cloned().map(Err).collect(),
            v.iter().map(|x| x.to_string()).collect(),
            axis_label(&g.axes[yp], false),
            Some(yp),
        )
    };
    Some(HeatmapLayout {
        xlabels: betas.iter().map(|b| b.to_string()).collect(),
        betas,
        ys,
        ylabels,
        ylabel,
        beta_pos: bp,
        facet_axes: (0..g.axes.len())
            .filter(|&i| i != bp && Some(i) != y_pos)
            .map(|i| (i, g.axes[i].clone()))
            .collect(),
        y_pos,
    })
}

impl HeatmapLayout {
    /// Per facet, `cells[y][x]` of statistic `si`.
    fn cells(&self, rows: &[GroupRow], si: usize) -> Vec<(Facet, Vec<Vec<plot::HeatCell>>)> {
        let mut out: BTreeMap<Facet, Vec<Vec<plot::HeatCell>>> = BTreeMap::new();
        for r in rows {
            let Paired::Diff { diff, .. } = &r.paired else {
                continue;
            };
            let facet = Facet {
                axes: self
                    .facet_axes
                    .iter()
                    .map(|(i, a)| (a.clone(), r.key.axes[*i].clone()))
                    .collect(),
                model: None,
            };
            let Some(x) = self
                .betas
                .iter()
                .position(|b| *b == r.key.axes[self.beta_pos])
            else {
                continue;
            };
            let yv = match self.y_pos {
                None => r.key.model.map(Ok),
                Some(p) => Some(Err(r.key.axes[p].clone())),
            };
            let Some(y) = yv.and_then(|yv| self.ys.iter().position(|v| *v == yv)) else {
                continue;
            };
            let grid = out
                .entry(facet)
                .or_insert_with(|| vec![vec![None; self.betas.len()]; self.ys.len()]);
            let c = &diff[si];
            grid[y][x] = Some((c.point, c.lo > 0.0 || c.hi < 0.0));
        }
        out.into_iter().collect()
    }
}

fn keyed_label(g: &Grouping, axes: &[AxisValue]) -> String {
    g.axes
        .iter()
        .zip(axes)
        .map(|(a, v)| format!("{a}={v}"))
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trailing_mean_full_windows() {
        let xs = [1.0f32, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(trailing_mean(&xs, 2), vec![1.5, 2.5, 3.5, 4.5]);
        assert_eq!(trailing_mean(&xs, 5), vec![3.0]);
        // Window longer than the data: cut to the data.
        assert_eq!(trailing_mean(&xs, 9), vec![3.0]);
        assert_eq!(trailing_mean(&xs, 1), vec![1.0, 2.0, 3.0, 4.0, 5.0]);
        assert!(trailing_mean(&[], 3).is_empty());
    }

    #[test]
    fn decimation_keeps_ends() {
        assert_eq!(decimated(5, 250), vec![0, 1, 2, 3, 4]);
        let d = decimated(1000, 250);
        assert_eq!(d.len(), 251); // 0, 4, …, 996 and the last, 999
        assert_eq!(d[1], 4);
        assert_eq!(*d.last().unwrap(), 999);
        let d = decimated(1001, 250);
        assert_eq!(d[0], 0);
        assert_eq!(*d.last().unwrap(), 1000);
        assert!(d.len() <= 252);
        assert!(decimated(0, 10).is_empty());
    }

    #[test]
    fn median_band_degenerate_cases() {
        let a = [1.0, 2.0, 3.0];
        // Identical curves: zero-width band at the value.
        let (m, lo, hi) = median_band(&[&a, &a, &a], 200, 1);
        assert_eq!(m, a.to_vec());
        assert_eq!(lo, a.to_vec());
        assert_eq!(hi, a.to_vec());
        // One curve.
        let (m, lo, _) = median_band(&[&a], 50, 1);
        assert_eq!((m, lo), (a.to_vec(), a.to_vec()));
        // Cut to the shortest; no replicates → NaN band.
        let b = [5.0, 6.0];
        let (m, lo, hi) = median_band(&[&a, &b], 0, 1);
        assert_eq!(m, vec![3.0, 4.0]);
        assert!(lo.iter().chain(&hi).all(|v| v.is_nan()));
        assert_eq!(median_band(&[], 10, 1).0.len(), 0);
    }

    #[test]
    fn median_band_matches_direct_bootstrap() {
        // The rank trick must give the bootstrap distribution of the median:
        // compare with the direct percentile bootstrap at many replicates.
        let n = 15;
        let curves: Vec<Vec<f64>> = (0..n)
            .map(|s| {
                (0..4)
                    .map(|x| ((s * 37 + x * 11) % 23) as f64 + 0.5 * x as f64)
                    .collect()
            })
            .collect();
        let refs: Vec<&[f64]> = curves.iter().map(|c| c.as_slice()).collect();
        let reps = 20_000;
        let (m, lo, hi) = median_band(&refs, reps, 3);
        for x in 0..4 {
            let col: Vec<f64> = curves.iter().map(|c| c[x]).collect();
            let direct = stats::bootstrap_ci(&col, stats::median, reps, LEVEL, 11);
            assert_eq!(m[x], direct.point);
            assert!(
                (lo[x] - direct.lo).abs() <= 1.0,
                "{} vs {}",
                lo[x],
                direct.lo
            );
            assert!(
                (hi[x] - direct.hi).abs() <= 1.0,
                "{} vs {}",
                hi[x],
                direct.hi
            );
            assert!(lo[x] <= m[x] && m[x] <= hi[x]);
        }
    }

    #[test]
    fn training_band_brackets_mean() {
        let curves: Vec<Vec<f64>> = (0..8)
            .map(|s| (0..30).map(|e| (e * 3 + s * 7 % 5) as f64).collect())
            .collect();
        let (x, c) = training_band(&curves, 20, 500, 0);
        assert_eq!(x.len(), 30);
        assert_eq!(x[0], 20.0);
        for i in 0..30 {
            let mean = curves.iter().map(|v| v[i]).sum::<f64>() / 8.0;
            assert!((c[0][i] - mean).abs() < 1e-12);
            assert!(c[1][i] <= mean && mean <= c[2][i]);
        }
        // Same input, same seed → same band.
        assert_eq!(training_band(&curves, 20, 500, 0).1, c);
    }

    #[test]
    fn facet_names() {
        let f = Facet {
            axes: vec![
                ("baseline".into(), AxisValue::Str("batch mean".into())),
                ("lr".into(), AxisValue::Float(0.01)),
            ],
            model: Some(2),
        };
        assert_eq!(f.suffix(), "_baseline-batch_mean_lr-0.01_model-2");
        assert_eq!(beta_label(&AxisValue::Float(-0.01)), "β = −0.01");
        assert_eq!(beta_label(&AxisValue::Float(-0.0)), "β = 0");
    }
}
