//! Per-run statistics, their aggregation across seeds per group, paired
//! comparisons against β = 0, and the printed / CSV / JSON tables.
//!
//! See [`crate::report`] for the formats.

use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;

use anyhow::{bail, Result};
use rayon::prelude::*;

use super::load::{normalize_zero, AxisValue, Dataset, ModelInfo, MODEL_PARAMS};
use super::stats::{self, Ci};
use super::ReportOptions;

/// Confidence level of every interval.
pub const LEVEL: f64 = 0.95;

/// How a statistic is printed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// In return units: 2 decimals.
    Return,
    /// A fraction or probability: 3 decimals.
    Fraction,
}

impl Kind {
    pub fn decimals(self) -> usize {
        match self {
            Kind::Return => 2,
            Kind::Fraction => 3,
        }
    }
}

/// What a per-run statistic computes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StatFn {
    Quantile,
    Cvar,
    Mean,
    Median,
    Iqm,
    CountBelow,
    FracBelow,
    MovingQuantileMean,
    /// Certainty equivalent at the run's own β (mean for β = 0).
    CeOwn,
    /// Certainty equivalent at a fixed evaluation β (`--ce-beta`).
    CeAt(f64),
    Variance,
    Std,
}

/// A per-run statistic.
#[derive(Debug, Clone, PartialEq)]
pub struct Stat {
    /// Column prefix in summary.csv / summary.json and table heading.
    pub key: String,
    pub kind: Kind,
    pub what: StatFn,
}

/// The statistics, in table order: the eight order / location statistics
/// (fixed positions, [`QUANTILE`] first), `ce` (own β), one `ce_{b}` per
/// `--ce-beta` value `b`, `variance`, `std`.
pub fn stat_list(opts: &ReportOptions) -> Vec<Stat> {
    use StatFn::*;
    let mut v: Vec<Stat> = [
        ("quantile", Quantile),
        ("cvar", Cvar),
        ("mean", Mean),
        ("median", Median),
        ("iqm", Iqm),
        ("count_below", CountBelow),
        ("frac_below", FracBelow),
        ("moving_quantile_mean", MovingQuantileMean),
        ("ce", CeOwn),
    ]
    .into_iter()
    .map(|(k, what)| Stat {
        key: k.to_string(),
        kind: if what == FracBelow {
            Kind::Fraction
        } else {
            Kind::Return
        },
        what,
    })
    .collect();
    for &b in &opts.ce_betas {
        v.push(Stat {
            key: format!("ce_{}", fmt_plain(b)),
            kind: Kind::Return,
            what: CeAt(b),
        });
    }
    for (k, what) in [("variance", Variance), ("std", Std)] {
        v.push(Stat {
            key: k.into(),
            kind: Kind::Return,
            what,
        });
    }
    v
}

/// Index of the σ-quantile in [`stat_list`].
pub const QUANTILE: usize = 0;

/// Index of a statistic by its key.
pub fn stat_index(stats: &[Stat], key: &str) -> Option<usize> {
    stats.iter().position(|s| s.key == key)
}

/// Human description of a statistic for headings.
pub fn describe(st: &Stat, opts: &ReportOptions) -> String {
    let s = opts.sigma;
    let t = fmt_plain(opts.threshold);
    match st.what {
        StatFn::Quantile => format!("{s}-quantile of the run's test returns"),
        StatFn::Cvar => format!("CVaR_{s}: mean of the run's worst ceil({s}·n) test returns"),
        StatFn::Mean => "mean test return".to_string(),
        StatFn::Median => "median test return".to_string(),
        StatFn::Iqm => "interquartile mean of the test returns".to_string(),
        StatFn::CountBelow => format!("number of test episodes with return < {t}"),
        StatFn::FracBelow => format!("fraction of test episodes with return < {t}"),
        StatFn::MovingQuantileMean => format!(
            "mean over the moving-window {s}-quantile curve (window {})",
            opts.window
        ),
        StatFn::CeOwn => "certainty equivalent CE_β = (1/β)·log mean e^{βR} of the test \
                          returns at the run's own β (mean for β = 0)"
            .to_string(),
        StatFn::CeAt(b) => format!(
            "certainty equivalent CE_{{{}}} = (1/β)·log mean e^{{βR}} of the test returns at \
             the evaluation β = {} (the same criterion for every agent)",
            fmt_plain(b),
            fmt_plain(b)
        ),
        StatFn::Variance => "variance of the test returns (n − 1 denominator)".to_string(),
        StatFn::Std => "standard deviation of the test returns (sqrt of variance)".to_string(),
    }
}

/// Shortest round-trip form of a float, `-0` as `0`.
pub fn fmt_plain(v: f64) -> String {
    format!("{}", normalize_zero(v))
}

/// The statistics of one run under one model, in `stats` order; `own_beta`
/// is the run's β (for `ce`). Also returns the moving-quantile curve.
pub fn run_stats(
    returns: &[f64],
    own_beta: f64,
    stats_list: &[Stat],
    opts: &ReportOptions,
) -> (Vec<f64>, Vec<f64>) {
    let moving = stats::moving_quantile(returns, opts.window, opts.sigma);
    let var = stats::variance(returns);
    let v = stats_list
        .iter()
        .map(|st| match st.what {
            StatFn::Quantile => stats::sigma_quantile(returns, opts.sigma),
            StatFn::Cvar => stats::cvar(returns, opts.sigma),
            StatFn::Mean => stats::mean(returns),
            StatFn::Median => stats::median(returns),
            StatFn::Iqm => stats::iqm(returns),
            StatFn::CountBelow => stats::count_below(returns, opts.threshold) as f64,
            StatFn::FracBelow => stats::fraction_below(returns, opts.threshold),
            StatFn::MovingQuantileMean => stats::mean(&moving),
            StatFn::CeOwn => stats::certainty_equivalent(returns, own_beta),
            StatFn::CeAt(b) => stats::certainty_equivalent(returns, b),
            StatFn::Variance => var,
            StatFn::Std => var.sqrt(),
        })
        .collect();
    (v, moving)
}

/// Key of a group: values of the grouping axes (in grouping order) and the
/// test model when it is a grouping dimension.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct GroupKey {
    pub axes: Vec<AxisValue>,
    pub model: Option<u32>,
}

/// One run in a group.
#[derive(Debug, Clone)]
pub struct Member {
    /// Index into [`Dataset::runs`]; `None` for a diverged run scored as
    /// the worst outcome (`--diverged worst`).
    pub run: Option<usize>,
    /// Index into that run's `test` vector (0 for a diverged stand-in).
    pub test: usize,
    pub run_id: u64,
    /// Values of the non-grouping axes (grid order): the pairing key.
    pub pair_key: Vec<AxisValue>,
    /// The run's `seed` axis value.
    pub seed: AxisValue,
    /// In [`stat_list`] order.
    pub stats: Vec<f64>,
    /// Number of test episodes of the run under this model.
    pub n: usize,
    /// Moving-window σ-quantile curve.
    pub moving: Vec<f64>,
}

impl Member {
    /// Whether this member stands in for a diverged run.
    pub fn is_diverged(&self) -> bool {
        self.run.is_none()
    }
}

/// A group of runs with its members' statistics.
#[derive(Debug, Clone)]
pub struct Group {
    pub key: GroupKey,
    /// `axis=value` pairs joined by `, ` (with `model=i`): stable, used for
    /// bootstrap seeds and messages.
    pub label: String,
    pub members: Vec<Member>,
    pub n_diverged: usize,
    pub model: Option<ModelInfo>,
}

/// The grouping actually used.
#[derive(Debug, Clone)]
pub struct Grouping {
    /// Grouping axes (names), in grouping order.
    pub axes: Vec<String>,
    /// Their indices in [`Dataset::axes`].
    pub axis_idx: Vec<usize>,
    /// Whether the test model is a grouping dimension.
    pub by_model: bool,
    /// Position of `beta` in [`Grouping::axes`], if grouped by β.
    pub beta_pos: Option<usize>,
}

/// Resolve `--by` (and `--x`, which joins the grouping axes first when
/// `--by` does not list it) against the dataset's axes.
pub fn grouping(ds: &Dataset, by: &[String], x: Option<&str>) -> Result<Grouping> {
    let mut axes: Vec<String> = Vec::new();
    let mut force_model = false;
    if let Some(x) = x {
        if !ds.axes.iter().any(|a| a == x) || x == "seed" {
            bail!(
                "unknown axis `{x}` in --x: the dataset's axes are {}",
                ds.axes
                    .iter()
                    .filter(|a| *a != "seed")
                    .map(|a| format!("`{a}`"))
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
        let i = ds.axes.iter().position(|a| a == x).unwrap();
        if let Some(r) = ds.runs.iter().find(|r| r.axes[i].as_f64().is_none()) {
            bail!("--x {x}: the axis is not numeric (value `{}`)", r.axes[i]);
        }
        if !by.is_empty() && !by.iter().any(|a| a == x) {
            axes.push(x.to_string());
        }
    }
    if by.is_empty() {
        axes = ds.axes.iter().filter(|a| *a != "seed").cloned().collect();
    } else {
        for a in by {
            if a == "model" || a == "model_length" {
                force_model = true;
                continue;
            }
            if !ds.axes.contains(a) {
                bail!(
                    "unknown grouping axis `{a}` in --by: the dataset's axes are {} \
                     (plus `model` for the test model)",
                    ds.axes
                        .iter()
                        .map(|x| format!("`{x}`"))
                        .collect::<Vec<_>>()
                        .join(", ")
                );
            }
            if !axes.contains(a) {
                axes.push(a.clone());
            }
        }
    }
    let axis_idx = axes
        .iter()
        .map(|a| ds.axes.iter().position(|x| x == a).unwrap())
        .collect();
    let beta_pos = axes.iter().position(|a| a == "beta");
    Ok(Grouping {
        axes,
        axis_idx,
        by_model: force_model || ds.models.len() > 1,
        beta_pos,
    })
}

/// Stable 64-bit FNV-1a hash.
pub fn fnv1a(s: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in s.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// Bootstrap seed for a purpose `tag` (e.g. a group label): a SplitMix64
/// mix of the user's seed and the tag's FNV-1a hash, so every group is
/// resampled with its own, reproducible stream (stratified bootstrap).
pub fn derive_seed(base: u64, tag: &str) -> u64 {
    let mut z = base ^ fnv1a(tag);
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn group_label(g: &Grouping, key: &GroupKey) -> String {
    let mut parts: Vec<String> = g
        .axes
        .iter()
        .zip(&key.axes)
        .map(|(a, v)| format!("{a}={v}"))
        .collect();
    if let Some(m) = key.model {
        parts.push(format!("model={m}"));
    }
    if parts.is_empty() {
        "all".to_string()
    } else {
        parts.join(", ")
    }
}

/// The β of a run: its `beta` axis value, else the grid's base β (from
/// `rsem.config`), else NaN (then `ce` is NA).
fn own_beta(ds: &Dataset, axes: &[AxisValue]) -> f64 {
    if let Some(i) = ds.axes.iter().position(|a| a == "beta") {
        return axes[i].as_f64().unwrap_or(f64::NAN);
    }
    ds.config
        .as_ref()
        .and_then(|c| c.get("base").and_then(|b| b.get("beta")).or(c.get("beta")))
        .and_then(|v| v.as_f64())
        .unwrap_or(f64::NAN)
}

/// Build the groups (sorted by key) and compute every member's statistics.
///
/// With `worst = Some(w)` (`--diverged worst`), every diverged run with
/// known axis values enters its group as a member whose test returns are
/// its own worst return ([`super::worst::Worst::of`]) on every test episode, under every
/// test model; the number of test episodes is the largest of any used run under that
/// model (its configured count when no run was tested under it). With `None`
/// (`--diverged drop`) diverged runs are only counted.
pub fn build_groups(
    ds: &Dataset,
    g: &Grouping,
    opts: &ReportOptions,
    stats_list: &[Stat],
    worst: Option<&super::worst::Worst>,
) -> Vec<Group> {
    let seed_idx = ds.axes.iter().position(|a| a == "seed").unwrap();
    let pair_idx: Vec<usize> = (0..ds.axes.len())
        .filter(|i| !g.axis_idx.contains(i))
        .collect();
    let key_axes = |axes: &[AxisValue]| -> Vec<AxisValue> {
        g.axis_idx.iter().map(|&i| axes[i].clone()).collect()
    };

    // Work items per group: (Some(run), test index) or (None, diverged index, model).
    type Item = (Option<usize>, usize, u32);
    let mut items: BTreeMap<GroupKey, Vec<Item>> = BTreeMap::new();
    let mut n_test: BTreeMap<u32, usize> = BTreeMap::new();
    for (ri, run) in ds.runs.iter().enumerate() {
        for (ti, (m, xs)) in run.test.iter().enumerate() {
            let key = GroupKey {
                axes: key_axes(&run.axes),
                model: g.by_model.then_some(*m),
            };
            items.entry(key).or_default().push((Some(ri), ti, *m));
            let e = n_test.entry(*m).or_default();
            *e = (*e).max(xs.len());
        }
    }
    // Groups that only have diverged runs still get a row.
    let model_keys: Vec<Option<u32>> = if g.by_model {
        ds.models.iter().map(|m| Some(m.index)).collect()
    } else {
        vec![None]
    };
    let mut diverged: HashMap<Vec<AxisValue>, usize> = HashMap::new();
    for (di, d) in ds.diverged.iter().enumerate() {
        if let Some(ax) = &d.axes {
            *diverged.entry(key_axes(ax)).or_default() += 1;
            if worst.is_some() {
                for m in &ds.models {
                    let known = worst.and_then(|w| w.episodes(d.run_id)).unwrap_or(0);
                    if n_test.get(&m.index).copied().unwrap_or(0) == 0 && known == 0 {
                        continue;
                    }
                    let key = GroupKey {
                        axes: key_axes(ax),
                        model: g.by_model.then_some(m.index),
                    };
                    items.entry(key).or_default().push((None, di, m.index));
                }
            }
        }
    }
    for k in diverged.keys() {
        for &m in &model_keys {
            items
                .entry(GroupKey {
                    axes: k.clone(),
                    model: m,
                })
                .or_default();
        }
    }

    items
        .into_iter()
        .map(|(key, work)| {
            let mut members: Vec<Member> = work
                .par_iter()
                .map(|&(ri, ti, m)| {
                    let (axes, run_id, xs) = match ri {
                        Some(ri) => {
                            let run = &ds.runs[ri];
                            let xs: Vec<f64> =
                                run.test[ti].1.iter().map(|&v| f64::from(v)).collect();
                            (&run.axes, run.run_id, xs)
                        }
                        None => {
                            let d = &ds.diverged[ti];
                            let w = worst.expect("diverged members only under --diverged worst");
                            let n = n_test.get(&m).copied().unwrap_or(0);
                            let n = if n > 0 {
                                n
                            } else {
                                w.episodes(d.run_id).unwrap_or(0)
                            };
                            (d.axes.as_ref().unwrap(), d.run_id, vec![w.of(d.run_id); n])
                        }
                    };
                    let (st, moving) = run_stats(&xs, own_beta(ds, axes), stats_list, opts);
                    Member {
                        run: ri,
                        test: if ri.is_some() { ti } else { 0 },
                        run_id,
                        pair_key: pair_idx.iter().map(|&i| axes[i].clone()).collect(),
                        seed: axes[seed_idx].clone(),
                        stats: st,
                        n: xs.len(),
                        moving,
                    }
                })
                .collect();
            members.sort_by(|a, b| a.pair_key.cmp(&b.pair_key).then(a.run_id.cmp(&b.run_id)));
            let model = key
                .model
                .and_then(|m| ds.models.iter().find(|x| x.index == m).copied());
            Group {
                label: group_label(g, &key),
                n_diverged: diverged.get(&key.axes).copied().unwrap_or(0),
                key,
                members,
                model,
            }
        })
        .collect()
}

/// The aggregated row of one group.
#[derive(Debug, Clone)]
pub struct GroupRow {
    pub key: GroupKey,
    pub label: String,
    pub model: Option<ModelInfo>,
    /// Number of runs (resampling units; one per seed with the default
    /// grouping), diverged stand-ins included under `--diverged worst`.
    pub n_seeds: usize,
    pub n_diverged: usize,
    /// Smallest number of test episodes of a run in the group.
    pub n_test_episodes: usize,
    /// Mean over seeds of each statistic ([`stat_list`] order), with its
    /// bootstrap CI.
    pub stats: Vec<Ci>,
    /// Paired comparison with β = 0, if this group has a β = 0 counterpart.
    pub paired: Paired,
}

/// Paired comparison state of a group.
#[derive(Debug, Clone)]
pub enum Paired {
    /// No comparison (no β axis in the grouping, or no β = 0 group at all).
    None,
    /// This is a β = 0 group (the reference).
    Reference,
    /// β ≠ 0 but no β = 0 group with the same other values (or no common
    /// seeds).
    Unmatched,
    /// Δ = stat(β) − stat(β = 0) on common seeds, and P(q_β > q_0).
    Diff {
        n_pairs: usize,
        /// Per statistic, in [`stat_list`] order.
        diff: Vec<Ci>,
        /// Two-sided bootstrap p-value of Δ = 0 per statistic.
        p: Vec<f64>,
        /// Holm-adjusted `p` over the table's comparisons (all `Diff` rows
        /// of the same statistic).
        p_holm: Vec<f64>,
        p_improve: Ci,
    },
}

fn is_beta_zero(v: &AxisValue) -> bool {
    v.as_f64() == Some(0.0)
}

/// Aggregate the groups: across-seed means with bootstrap CIs, paired
/// comparisons with β = 0, and Holm-adjusted p-values per statistic.
pub fn aggregate(
    groups: &[Group],
    g: &Grouping,
    opts: &ReportOptions,
    n_stats: usize,
) -> Vec<GroupRow> {
    let index: HashMap<&GroupKey, usize> = groups
        .iter()
        .enumerate()
        .map(|(i, x)| (&x.key, i))
        .collect();
    let any_zero = g
        .beta_pos
        .is_some_and(|p| groups.iter().any(|x| is_beta_zero(&x.key.axes[p])));
    let mut rows: Vec<GroupRow> = groups
        .par_iter()
        .map(|grp| {
            let seed = derive_seed(opts.bootstrap_seed, &grp.label);
            let stats_ci: Vec<Ci> = (0..n_stats)
                .map(|s| {
                    let vals: Vec<f64> = grp.members.iter().map(|m| m.stats[s]).collect();
                    stats::bootstrap_ci(&vals, stats::mean, opts.bootstrap_reps, LEVEL, seed)
                })
                .collect();
            let paired = match g.beta_pos {
                Some(p) if any_zero => {
                    if is_beta_zero(&grp.key.axes[p]) {
                        Paired::Reference
                    } else {
                        let mut rkey = grp.key.clone();
                        rkey.axes[p] = AxisValue::Float(0.0);
                        match index.get(&rkey).map(|&i| &groups[i]) {
                            Some(reference) => pair(grp, reference, opts, n_stats),
                            None => Paired::Unmatched,
                        }
                    }
                }
                _ => Paired::None,
            };
            GroupRow {
                key: grp.key.clone(),
                label: grp.label.clone(),
                model: grp.model,
                n_seeds: grp.members.len(),
                n_diverged: grp.n_diverged,
                n_test_episodes: grp.members.iter().map(|m| m.n).min().unwrap_or(0),
                stats: stats_ci,
                paired,
            }
        })
        .collect();
    for s in 0..n_stats {
        let ps: Vec<f64> = rows
            .iter()
            .map(|r| match &r.paired {
                Paired::Diff { p, .. } => p[s],
                _ => f64::NAN,
            })
            .collect();
        for (r, h) in rows.iter_mut().zip(stats::holm(&ps)) {
            if let Paired::Diff { p_holm, .. } = &mut r.paired {
                p_holm[s] = h;
            }
        }
    }
    rows
}

/// Pair the members of `grp` and `reference` by their pairing key (seed
/// and any non-grouping axes).
fn pair(grp: &Group, reference: &Group, opts: &ReportOptions, n_stats: usize) -> Paired {
    let mut by_key: HashMap<&[AxisValue], Vec<&Member>> = HashMap::new();
    for m in &reference.members {
        by_key.entry(&m.pair_key).or_default().push(m);
    }
    let mut used: HashMap<&[AxisValue], usize> = HashMap::new();
    let mut pairs: Vec<(&Member, &Member)> = Vec::new();
    for m in &grp.members {
        if let Some(cands) = by_key.get(m.pair_key.as_slice()) {
            let k = used.entry(&m.pair_key).or_default();
            if let Some(r) = cands.get(*k) {
                pairs.push((m, r));
                *k += 1;
            }
        }
    }
    if pairs.is_empty() {
        return Paired::Unmatched;
    }
    let seed = derive_seed(opts.bootstrap_seed, &format!("{} | paired", grp.label));
    let (diff, p): (Vec<Ci>, Vec<f64>) = (0..n_stats)
        .map(|s| {
            let a: Vec<f64> = pairs.iter().map(|p| p.0.stats[s]).collect();
            let b: Vec<f64> = pairs.iter().map(|p| p.1.stats[s]).collect();
            stats::paired_diff_ci_p(&a, &b, opts.bootstrap_reps, LEVEL, seed)
        })
        .unzip();
    let a: Vec<f64> = pairs.iter().map(|p| p.0.stats[QUANTILE]).collect();
    let b: Vec<f64> = pairs.iter().map(|p| p.1.stats[QUANTILE]).collect();
    Paired::Diff {
        n_pairs: pairs.len(),
        diff,
        p_holm: vec![f64::NAN; p.len()],
        p,
        p_improve: stats::prob_improvement_ci(&a, &b, opts.bootstrap_reps, LEVEL, seed),
    }
}

/// Multiple-comparison summary of one statistic's paired column: how many
/// of the `m` comparisons have a CI that excludes 0, how many a 95% CI
/// would exclude by chance if no β had an effect (`0.05·m`), and how many
/// have a Holm-adjusted p below 0.05.
pub fn multiplicity(rows: &[GroupRow], s: usize) -> (usize, usize, f64, usize) {
    let mut m = 0;
    let mut excl = 0;
    let mut holm_sig = 0;
    for r in rows {
        if let Paired::Diff { diff, p_holm, .. } = &r.paired {
            let c = &diff[s];
            if c.lo.is_nan() || c.hi.is_nan() {
                continue;
            }
            m += 1;
            if c.lo > 0.0 || c.hi < 0.0 {
                excl += 1;
            }
            if p_holm[s] < 1.0 - LEVEL {
                holm_sig += 1;
            }
        }
    }
    (m, excl, (1.0 - LEVEL) * m as f64, holm_sig)
}

// ---------------------------------------------------------------------------
// Formatting
// ---------------------------------------------------------------------------

/// `v` with `decimals` decimals, `NA` for NaN / infinite.
pub fn fmt_fixed(v: f64, decimals: usize) -> String {
    if v.is_finite() {
        format!("{v:.decimals$}")
    } else {
        "NA".to_string()
    }
}

/// `point [lo, hi]` with fixed decimals.
pub fn fmt_ci(c: &Ci, decimals: usize) -> String {
    format!(
        "{} [{}, {}]",
        fmt_fixed(c.point, decimals),
        fmt_fixed(c.lo, decimals),
        fmt_fixed(c.hi, decimals)
    )
}

/// Whether any row has a paired comparison column.
pub fn has_paired(rows: &[GroupRow]) -> bool {
    rows.iter().any(|r| !matches!(r.paired, Paired::None))
}

/// Group-key column names of the printed tables.
fn key_headers(g: &Grouping) -> Vec<String> {
    let mut h = g.axes.clone();
    if g.by_model {
        h.push("model".into());
        h.push("model_length".into());
    }
    h
}

fn key_cells(g: &Grouping, r: &GroupRow) -> Vec<String> {
    let mut c: Vec<String> = r.key.axes.iter().map(|v| v.to_string()).collect();
    if g.by_model {
        c.push(r.key.model.map(|m| m.to_string()).unwrap_or_default());
        c.push(r.model.map(|m| m.length_label()).unwrap_or_default());
    }
    c
}

fn md_row(cells: &[String]) -> String {
    format!("| {} |\n", cells.join(" | "))
}

fn md_align(n_left: usize, n: usize) -> String {
    let cells: Vec<&str> = (0..n)
        .map(|i| if i < n_left { ":---" } else { "---:" })
        .collect();
    format!("|{}|\n", cells.join("|"))
}

/// The printed tables (Markdown pipe tables; also embedded in report.md and
/// printed to stdout). The format is documented in [`crate::report`].
pub fn render_tables(
    rows: &[GroupRow],
    g: &Grouping,
    opts: &ReportOptions,
    stats_list: &[Stat],
) -> String {
    let mut out = String::new();
    let keys = key_headers(g);
    let paired = has_paired(rows);

    // Overview.
    let _ = writeln!(out, "### groups");
    let _ = writeln!(out);
    let mut h = keys.clone();
    h.extend(["n_seeds", "n_diverged", "n_test_episodes"].map(String::from));
    if paired {
        h.push("n_pairs".into());
    }
    out.push_str(&md_row(&h));
    out.push_str(&md_align(keys.len(), h.len()));
    for r in rows {
        let mut c = key_cells(g, r);
        c.push(r.n_seeds.to_string());
        c.push(r.n_diverged.to_string());
        c.push(r.n_test_episodes.to_string());
        if paired {
            c.push(match &r.paired {
                Paired::Diff { n_pairs, .. } => n_pairs.to_string(),
                Paired::Reference => "ref".into(),
                _ => "NA".into(),
            });
        }
        out.push_str(&md_row(&c));
    }

    for (s, stat) in stats_list.iter().enumerate() {
        let d = stat.kind.decimals();
        let _ = writeln!(out);
        let _ = writeln!(out, "### {}", stat.key);
        let _ = writeln!(out);
        let _ = writeln!(
            out,
            "{}; mean over seeds [{}% CI].",
            describe(stat, opts),
            LEVEL * 100.0
        );
        let _ = writeln!(out);
        let mut h = keys.clone();
        h.push("n_seeds".into());
        h.push("n_diverged".into());
        h.push(stat.key.clone());
        if paired {
            h.push("diff_vs_beta0".into());
            h.push("p_holm".into());
            if s == QUANTILE {
                h.push("p_improve".into());
            }
        }
        out.push_str(&md_row(&h));
        out.push_str(&md_align(keys.len(), h.len()));
        for r in rows {
            let mut c = key_cells(g, r);
            c.push(r.n_seeds.to_string());
            c.push(r.n_diverged.to_string());
            c.push(fmt_ci(&r.stats[s], d));
            if paired {
                match &r.paired {
                    Paired::Diff {
                        diff,
                        p_holm,
                        p_improve,
                        ..
                    } => {
                        c.push(fmt_ci(&diff[s], d));
                        c.push(fmt_fixed(p_holm[s], 3));
                        if s == QUANTILE {
                            c.push(fmt_ci(p_improve, 3));
                        }
                    }
                    other => {
                        let t = if matches!(other, Paired::Reference) {
                            "ref"
                        } else {
                            "NA"
                        };
                        c.push(t.into());
                        c.push(t.into());
                        if s == QUANTILE {
                            c.push(t.into());
                        }
                    }
                }
            }
            out.push_str(&md_row(&c));
        }
        if paired {
            let (m, excl, chance, holm_sig) = multiplicity(rows, s);
            let _ = writeln!(out);
            let _ = writeln!(
                out,
                "Multiple comparisons: {excl} of {m} paired {}% CIs exclude 0 (about {chance:.1} \
                 would by chance if β had no effect); {holm_sig} with Holm-adjusted p < 0.05.",
                LEVEL * 100.0
            );
            // A bootstrap p-value is at least 2/(R + 1): past m·that, Holm cannot reject
            // anything however large the effect, and the count above says nothing.
            let p_min = 2.0 / (opts.bootstrap_reps as f64 + 1.0);
            if m as f64 * p_min >= 1.0 - LEVEL {
                let need = (2.0 * m as f64 / (1.0 - LEVEL)).ceil() as u64;
                let _ = writeln!(
                    out,
                    "With {} bootstrap replicates no p-value is below {p_min:.4}, so Holm over \
                     {m} comparisons cannot reject any (its smallest adjusted p is {:.3}); \
                     `--reps {need}` or more lifts that floor.",
                    opts.bootstrap_reps,
                    (m as f64 * p_min).min(1.0)
                );
            }
        }
    }
    out
}

/// Full-precision float for CSV/JSON: shortest round-trip, empty if NaN.
fn csv_num(v: f64) -> String {
    if v.is_finite() {
        fmt_plain(v)
    } else {
        String::new()
    }
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// Column names of summary.csv (and keys of each summary.json row).
pub fn summary_columns(g: &Grouping, paired: bool, stats_list: &[Stat]) -> Vec<String> {
    let mut cols = g.axes.clone();
    if g.by_model {
        cols.push("model".into());
        for p in MODEL_PARAMS {
            cols.push(format!("model_{p}"));
        }
    }
    cols.extend(["n_seeds", "n_diverged", "n_test_episodes"].map(String::from));
    for st in stats_list {
        for suf in ["mean", "lo", "hi"] {
            cols.push(format!("{}_{suf}", st.key));
        }
    }
    if paired {
        cols.push("n_pairs".into());
        for st in stats_list {
            for suf in ["diff_mean", "diff_lo", "diff_hi", "diff_p", "diff_p_holm"] {
                cols.push(format!("{}_{suf}", st.key));
            }
        }
        cols.extend(["p_improve", "p_improve_lo", "p_improve_hi"].map(String::from));
    }
    cols
}

/// A cell of the machine-readable summary.
#[derive(Debug, Clone)]
enum Cell {
    Key(AxisValue),
    Int(usize),
    Num(f64),
    Missing,
}

fn summary_cells(r: &GroupRow, g: &Grouping, paired: bool) -> Vec<Cell> {
    let mut c: Vec<Cell> = r.key.axes.iter().cloned().map(Cell::Key).collect();
    if g.by_model {
        match (r.key.model, r.model) {
            (Some(m), Some(info)) => {
                c.push(Cell::Int(m as usize));
                c.extend(info.params().map(Cell::Num));
            }
            _ => c.extend(std::iter::repeat_n(Cell::Missing, 5)),
        }
    }
    c.push(Cell::Int(r.n_seeds));
    c.push(Cell::Int(r.n_diverged));
    c.push(Cell::Int(r.n_test_episodes));
    for ci in &r.stats {
        c.extend([Cell::Num(ci.point), Cell::Num(ci.lo), Cell::Num(ci.hi)]);
    }
    if paired {
        match &r.paired {
            Paired::Diff {
                n_pairs,
                diff,
                p,
                p_holm,
                p_improve,
            } => {
                c.push(Cell::Int(*n_pairs));
                for ((ci, pv), ph) in diff.iter().zip(p).zip(p_holm) {
                    c.extend([
                        Cell::Num(ci.point),
                        Cell::Num(ci.lo),
                        Cell::Num(ci.hi),
                        Cell::Num(*pv),
                        Cell::Num(*ph),
                    ]);
                }
                c.extend([
                    Cell::Num(p_improve.point),
                    Cell::Num(p_improve.lo),
                    Cell::Num(p_improve.hi),
                ]);
            }
            _ => c.extend(std::iter::repeat_n(
                Cell::Missing,
                1 + 5 * r.stats.len() + 3,
            )),
        }
    }
    c
}

/// summary.csv: header + one line per group, full precision.
pub fn summary_csv(rows: &[GroupRow], g: &Grouping, stats_list: &[Stat]) -> String {
    let paired = has_paired(rows);
    let mut out = summary_columns(g, paired, stats_list).join(",");
    out.push('\n');
    for r in rows {
        let line: Vec<String> = summary_cells(r, g, paired)
            .into_iter()
            .map(|c| match c {
                Cell::Key(v) => csv_field(&v.to_string()),
                Cell::Int(i) => i.to_string(),
                Cell::Num(v) => csv_num(v),
                Cell::Missing => String::new(),
            })
            .collect();
        out.push_str(&line.join(","));
        out.push('\n');
    }
    out
}

/// The rows of summary.json: objects with the summary.csv columns as keys,
/// in column order (NaN / missing → `null`), serialised one per line.
pub fn summary_json_rows(rows: &[GroupRow], g: &Grouping, stats_list: &[Stat]) -> Vec<String> {
    let paired = has_paired(rows);
    let cols = summary_columns(g, paired, stats_list);
    rows.iter()
        .map(|r| {
            let fields: Vec<String> = cols
                .iter()
                .zip(summary_cells(r, g, paired))
                .map(|(k, c)| {
                    let v = match c {
                        Cell::Key(v) => v.to_json(),
                        Cell::Int(i) => serde_json::Value::from(i),
                        Cell::Num(v) => serde_json::Number::from_f64(normalize_zero(v))
                            .map(serde_json::Value::Number)
                            .unwrap_or(serde_json::Value::Null),
                        Cell::Missing => serde_json::Value::Null,
                    };
                    format!("{}: {}", serde_json::Value::String(k.clone()), v)
                })
                .collect();
            format!("{{{}}}", fields.join(", "))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_formatting() {
        assert_eq!(fmt_fixed(1.0 / 3.0, 2), "0.33");
        assert_eq!(fmt_fixed(f64::NAN, 2), "NA");
        assert_eq!(fmt_fixed(0.5, 3), "0.500");
        let c = Ci {
            point: 1.0,
            lo: 0.5,
            hi: 2.25,
        };
        assert_eq!(fmt_ci(&c, 2), "1.00 [0.50, 2.25]");
        assert_eq!(csv_num(f64::NAN), "");
        assert_eq!(csv_num(-0.0), "0");
        assert_eq!(csv_num(0.1), "0.1");
        assert_eq!(csv_field("a,b"), "\"a,b\"");
    }

    #[test]
    fn seeds_are_stable_and_distinct() {
        assert_eq!(fnv1a(""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a("a"), 0xaf63_dc4c_8601_ec8c);
        assert_ne!(derive_seed(0, "beta=0"), derive_seed(0, "beta=0.01"));
        assert_ne!(derive_seed(0, "beta=0"), derive_seed(1, "beta=0"));
        assert_eq!(derive_seed(3, "x"), derive_seed(3, "x"));
    }

    #[test]
    fn run_statistics() {
        let opts = ReportOptions {
            sigma: 0.05,
            window: 5,
            threshold: 10.0,
            ..ReportOptions::default()
        };
        let xs: Vec<f64> = (1..=20).map(f64::from).collect();
        let list = stat_list(&opts);
        let (v, moving) = run_stats(&xs, 0.5, &list, &opts);
        assert_eq!(v[QUANTILE], 2.0); // floor(0.05·20)+1 = 2nd smallest
        assert_eq!(v[1], 1.0); // worst ceil(1) = 1 value
        assert_eq!(v[2], 10.5);
        assert_eq!(v[3], 10.5);
        assert_eq!(v[4], 10.5);
        assert_eq!(v[5], 9.0);
        assert_eq!(v[6], 0.45);
        assert_eq!(moving.len(), 16);
        assert_eq!(moving[0], 1.0); // window of 5: floor(0.25)+1 = minimum
        assert_eq!(
            v[7],
            stats::mean(&(1..=16).map(f64::from).collect::<Vec<_>>())
        );
        // ce (own β = 0.5), ce_-0.01, ce_0.01, variance, std.
        let keys: Vec<&str> = list.iter().map(|s| s.key.as_str()).collect();
        assert_eq!(
            &keys[8..],
            &["ce", "ce_-0.01", "ce_0.01", "variance", "std"]
        );
        assert_eq!(v[8], stats::certainty_equivalent(&xs, 0.5));
        assert_eq!(v[9], stats::certainty_equivalent(&xs, -0.01));
        assert_eq!(v[10], stats::certainty_equivalent(&xs, 0.01));
        assert_eq!(v[11], 35.0); // var(1..=20, ddof=1) = 20·21/12
        assert_eq!(v[12], 35f64.sqrt());
    }
}
