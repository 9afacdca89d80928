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

/// A per-run statistic.
#[derive(Debug, Clone, Copy)]
pub struct Stat {
    /// Column prefix in summary.csv / summary.json and table heading.
    pub key: &'static str,
    pub kind: Kind,
}

/// The statistics, in table order.
pub const STATS: [Stat; 8] = [
    Stat {
        key: "quantile",
        kind: Kind::Return,
    },
    Stat {
        key: "cvar",
        kind: Kind::Return,
    },
    Stat {
        key: "mean",
        kind: Kind::Return,
    },
    Stat {
        key: "median",
        kind: Kind::Return,
    },
    Stat {
        key: "iqm",
        kind: Kind::Return,
    },
    Stat {
        key: "count_below",
        kind: Kind::Return,
    },
    Stat {
        key: "frac_below",
        kind: Kind::Fraction,
    },
    Stat {
        key: "moving_quantile_mean",
        kind: Kind::Return,
    },
];

/// Number of statistics.
pub const N_STATS: usize = STATS.len();
/// Index of the σ-quantile in [`STATS`].
pub const QUANTILE: usize = 0;

/// Human description of statistic `i` for headings.
pub fn describe(i: usize, opts: &ReportOptions) -> String {
    let s = opts.sigma;
    let t = fmt_plain(opts.threshold);
    match STATS[i].key {
        "quantile" => format!("{s}-quantile of the run's test returns"),
        "cvar" => format!("CVaR_{s}: mean of the run's worst ceil({s}·n) test returns"),
        "mean" => "mean test return".to_string(),
        "median" => "median test return".to_string(),
        "iqm" => "interquartile mean of the test returns".to_string(),
        "count_below" => format!("number of test episodes with return < {t}"),
        "frac_below" => format!("fraction of test episodes with return < {t}"),
        "moving_quantile_mean" => format!(
            "mean over the moving-window {s}-quantile curve (window {})",
            opts.window
        ),
        _ => unreachable!(),
    }
}

/// Shortest round-trip form of a float, `-0` as `0`.
pub fn fmt_plain(v: f64) -> String {
    format!("{}", normalize_zero(v))
}

/// The statistics of one run under one model.
pub fn run_stats(returns: &[f64], opts: &ReportOptions) -> ([f64; N_STATS], Vec<f64>) {
    let moving = stats::moving_quantile(returns, opts.window, opts.sigma);
    let v = [
        stats::sigma_quantile(returns, opts.sigma),
        stats::cvar(returns, opts.sigma),
        stats::mean(returns),
        stats::median(returns),
        stats::iqm(returns),
        stats::count_below(returns, opts.threshold) as f64,
        stats::fraction_below(returns, opts.threshold),
        stats::mean(&moving),
    ];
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
    /// Index into [`Dataset::runs`].
    pub run: usize,
    /// Index into that run's `test` vector.
    pub test: usize,
    /// Values of the non-grouping axes (grid order): the pairing key.
    pub pair_key: Vec<AxisValue>,
    /// The run's `seed` axis value.
    pub seed: AxisValue,
    pub stats: [f64; N_STATS],
    /// Number of test episodes of the run under this model.
    pub n: usize,
    /// Moving-window σ-quantile curve.
    pub moving: Vec<f64>,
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

/// Resolve `--by` against the dataset's axes.
pub fn grouping(ds: &Dataset, by: &[String]) -> Result<Grouping> {
    let mut axes: Vec<String> = Vec::new();
    let mut force_model = false;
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

/// Build the groups (sorted by key) and compute every member's statistics.
pub fn build_groups(ds: &Dataset, g: &Grouping, opts: &ReportOptions) -> Vec<Group> {
    let seed_idx = ds.axes.iter().position(|a| a == "seed").unwrap();
    let pair_idx: Vec<usize> = (0..ds.axes.len())
        .filter(|i| !g.axis_idx.contains(i))
        .collect();
    let key_axes = |axes: &[AxisValue]| -> Vec<AxisValue> {
        g.axis_idx.iter().map(|&i| axes[i].clone()).collect()
    };

    // (run, test index) work items per group.
    let mut items: BTreeMap<GroupKey, Vec<(usize, usize)>> = BTreeMap::new();
    for (ri, run) in ds.runs.iter().enumerate() {
        for (ti, (m, _)) in run.test.iter().enumerate() {
            let key = GroupKey {
                axes: key_axes(&run.axes),
                model: g.by_model.then_some(*m),
            };
            items.entry(key).or_default().push((ri, ti));
        }
    }
    // Groups that only have diverged runs still get a row.
    let model_keys: Vec<Option<u32>> = if g.by_model {
        ds.models.iter().map(|m| Some(m.index)).collect()
    } else {
        vec![None]
    };
    let mut diverged: HashMap<Vec<AxisValue>, usize> = HashMap::new();
    for d in &ds.diverged {
        if let Some(ax) = &d.axes {
            *diverged.entry(key_axes(ax)).or_default() += 1;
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
                .map(|&(ri, ti)| {
                    let run = &ds.runs[ri];
                    let xs: Vec<f64> = run.test[ti].1.iter().map(|&v| f64::from(v)).collect();
                    let (st, moving) = run_stats(&xs, opts);
                    Member {
                        run: ri,
                        test: ti,
                        pair_key: pair_idx.iter().map(|&i| run.axes[i].clone()).collect(),
                        seed: run.axes[seed_idx].clone(),
                        stats: st,
                        n: xs.len(),
                        moving,
                    }
                })
                .collect();
            members.sort_by(|a, b| {
                a.pair_key
                    .cmp(&b.pair_key)
                    .then(ds.runs[a.run].run_id.cmp(&ds.runs[b.run].run_id))
            });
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
    /// grouping).
    pub n_seeds: usize,
    pub n_diverged: usize,
    /// Smallest number of test episodes of a run in the group.
    pub n_test_episodes: usize,
    /// Mean over seeds of each statistic, with its bootstrap CI.
    pub stats: [Ci; N_STATS],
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
        /// Per statistic, in [`STATS`] order (boxed to keep the enum small).
        diff: Box<[Ci; N_STATS]>,
        p_improve: Ci,
    },
}

fn is_beta_zero(v: &AxisValue) -> bool {
    v.as_f64() == Some(0.0)
}

/// Aggregate the groups: across-seed means with bootstrap CIs and paired
/// comparisons with β = 0.
pub fn aggregate(groups: &[Group], g: &Grouping, opts: &ReportOptions) -> Vec<GroupRow> {
    let index: HashMap<&GroupKey, usize> = groups
        .iter()
        .enumerate()
        .map(|(i, x)| (&x.key, i))
        .collect();
    let any_zero = g
        .beta_pos
        .is_some_and(|p| groups.iter().any(|x| is_beta_zero(&x.key.axes[p])));
    groups
        .par_iter()
        .map(|grp| {
            let seed = derive_seed(opts.bootstrap_seed, &grp.label);
            let stats_ci: [Ci; N_STATS] = std::array::from_fn(|s| {
                let vals: Vec<f64> = grp.members.iter().map(|m| m.stats[s]).collect();
                stats::bootstrap_ci(&vals, stats::mean, opts.bootstrap_reps, LEVEL, seed)
            });
            let paired = match g.beta_pos {
                Some(p) if any_zero => {
                    if is_beta_zero(&grp.key.axes[p]) {
                        Paired::Reference
                    } else {
                        let mut rkey = grp.key.clone();
                        rkey.axes[p] = AxisValue::Float(0.0);
                        match index.get(&rkey).map(|&i| &groups[i]) {
                            Some(reference) => pair(grp, reference, opts),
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
        .collect()
}

/// Pair the members of `grp` and `reference` by their pairing key (seed
/// and any non-grouping axes).
fn pair(grp: &Group, reference: &Group, opts: &ReportOptions) -> Paired {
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
    let diff: [Ci; N_STATS] = std::array::from_fn(|s| {
        let a: Vec<f64> = pairs.iter().map(|p| p.0.stats[s]).collect();
        let b: Vec<f64> = pairs.iter().map(|p| p.1.stats[s]).collect();
        stats::paired_diff_ci(&a, &b, opts.bootstrap_reps, LEVEL, seed)
    });
    let a: Vec<f64> = pairs.iter().map(|p| p.0.stats[QUANTILE]).collect();
    let b: Vec<f64> = pairs.iter().map(|p| p.1.stats[QUANTILE]).collect();
    Paired::Diff {
        n_pairs: pairs.len(),
        diff: Box::new(diff),
        p_improve: stats::prob_improvement_ci(&a, &b, opts.bootstrap_reps, LEVEL, seed),
    }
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
        c.push(r.model.map(|m| fmt_plain(m.length)).unwrap_or_default());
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
pub fn render_tables(rows: &[GroupRow], g: &Grouping, opts: &ReportOptions) -> String {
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

    for (s, stat) in STATS.iter().enumerate() {
        let d = stat.kind.decimals();
        let _ = writeln!(out);
        let _ = writeln!(out, "### {}", stat.key);
        let _ = writeln!(out);
        let _ = writeln!(
            out,
            "{}; mean over seeds [{}% CI].",
            describe(s, opts),
            LEVEL * 100.0
        );
        let _ = writeln!(out);
        let mut h = keys.clone();
        h.push("n_seeds".into());
        h.push(stat.key.into());
        if paired {
            h.push("diff_vs_beta0".into());
            if s == QUANTILE {
                h.push("p_improve".into());
            }
        }
        out.push_str(&md_row(&h));
        out.push_str(&md_align(keys.len(), h.len()));
        for r in rows {
            let mut c = key_cells(g, r);
            c.push(r.n_seeds.to_string());
            c.push(fmt_ci(&r.stats[s], d));
            if paired {
                match &r.paired {
                    Paired::Diff {
                        diff, p_improve, ..
                    } => {
                        c.push(fmt_ci(&diff[s], d));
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
                        if s == QUANTILE {
                            c.push(t.into());
                        }
                    }
                }
            }
            out.push_str(&md_row(&c));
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
pub fn summary_columns(g: &Grouping, paired: bool) -> Vec<String> {
    let mut cols = g.axes.clone();
    if g.by_model {
        cols.push("model".into());
        for p in MODEL_PARAMS {
            cols.push(format!("model_{p}"));
        }
    }
    cols.extend(["n_seeds", "n_diverged", "n_test_episodes"].map(String::from));
    for st in STATS {
        for suf in ["mean", "lo", "hi"] {
            cols.push(format!("{}_{suf}", st.key));
        }
    }
    if paired {
        cols.push("n_pairs".into());
        for st in STATS {
            for suf in ["diff_mean", "diff_lo", "diff_hi"] {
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
                p_improve,
            } => {
                c.push(Cell::Int(*n_pairs));
                for ci in diff.iter() {
                    c.extend([Cell::Num(ci.point), Cell::Num(ci.lo), Cell::Num(ci.hi)]);
                }
                c.extend([
                    Cell::Num(p_improve.point),
                    Cell::Num(p_improve.lo),
                    Cell::Num(p_improve.hi),
                ]);
            }
            _ => c.extend(std::iter::repeat_n(Cell::Missing, 1 + 3 * N_STATS + 3)),
        }
    }
    c
}

/// summary.csv: header + one line per group, full precision.
pub fn summary_csv(rows: &[GroupRow], g: &Grouping) -> String {
    let paired = has_paired(rows);
    let mut out = summary_columns(g, paired).join(",");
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
pub fn summary_json_rows(rows: &[GroupRow], g: &Grouping) -> Vec<String> {
    let paired = has_paired(rows);
    let cols = summary_columns(g, paired);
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
        let (v, moving) = run_stats(&xs, &opts);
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
    }
}
