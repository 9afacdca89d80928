//! Aggregation: per group the mean over seeds of every registered statistic with its
//! bootstrap interval, the paired comparison with the β = 0 group on common seeds, and
//! the Holm adjustment of each statistic's comparisons.

use std::collections::HashMap;

use rayon::prelude::*;

use super::group::{Group, GroupKey, Grouping, Member};
use super::load::{AxisValue, ModelInfo};
use super::options::{ReportOptions, LEVEL};
use super::seed::derive_seed;
use super::statistic::QUANTILE;
use super::stats::{self, Ci};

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
    /// Mean over seeds of each statistic ([`super::statistic::registry`] order), with its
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
        /// Per statistic, in [`super::statistic::registry`] order.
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

/// Whether any row has a paired comparison column.
pub fn has_paired(rows: &[GroupRow]) -> bool {
    rows.iter().any(|r| !matches!(r.paired, Paired::None))
}
