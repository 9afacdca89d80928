//! Groups: which runs are compared with which. The grouping axes (`--by`, `--x`, the
//! test model), each run's statistics under each test model (from the
//! [`super::statistic`] registry), diverged runs as their worst outcome, and the pairing
//! key that matches a run with its β = 0 counterpart.

use std::collections::{BTreeMap, HashMap};

use anyhow::{bail, Result};
use rayon::prelude::*;

use super::load::{AxisValue, Dataset, ModelInfo};
use super::options::ReportOptions;
use super::statistic::{run_stats, Stat};
use super::worst::Worst;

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
    /// In [`super::statistic::registry`] order.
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
/// its own worst return ([`Worst::of`]) on every test episode, under every
/// test model; the number of test episodes is the largest of any used run under that
/// model (its configured count when no run was tested under it). With `None`
/// (`--diverged drop`) diverged runs are only counted.
pub fn build_groups(
    ds: &Dataset,
    g: &Grouping,
    opts: &ReportOptions,
    stats_list: &[Stat],
    worst: Option<&Worst>,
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
