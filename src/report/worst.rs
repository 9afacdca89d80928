//! How diverged runs are scored: each as the worst outcome its own configuration allows.
//!
//! A diverged run has no test returns; under `--diverged worst` it enters every statistic
//! and pairing as its worst possible return on every test episode, so that a seed whose
//! training blew up counts against its β instead of vanishing from the comparison. The
//! bound is the run's own (its environment's, with its own `fall_penalty`, `max_steps`):
//! one dataset-wide value would score a risky_chain run with cart-pole's 0, above every
//! real chain return.

use std::collections::{HashMap, HashSet};
use std::path::Path;

use anyhow::{bail, Result};

use super::load::Dataset;
use super::number::fmt_plain;

/// How `--diverged worst` scores each diverged run: as its worst possible test return on
/// every test episode, each run by its *own* bound.
#[derive(Clone, Debug, PartialEq)]
pub struct Worst {
    /// The worst return of each diverged run (by run id).
    by_run: HashMap<u64, f64>,
    /// Test episodes per test model of each diverged run, where the dataset's grid says.
    episodes: HashMap<u64, usize>,
    /// The one value every run of the dataset shares, when it does (shown in the header).
    pub uniform: Option<f64>,
}

impl Worst {
    fn uniform(w: f64, ds: &Dataset) -> Worst {
        Worst {
            by_run: ds.diverged.iter().map(|d| (d.run_id, w)).collect(),
            episodes: HashMap::new(),
            uniform: Some(w),
        }
    }

    /// The worst return of diverged run `run_id` (NaN for a run it does not know).
    pub fn of(&self, run_id: u64) -> f64 {
        self.by_run.get(&run_id).copied().unwrap_or(f64::NAN)
    }

    /// Test episodes per model of diverged run `run_id` by its configuration, if known.
    pub fn episodes(&self, run_id: u64) -> Option<usize> {
        self.episodes.get(&run_id).copied()
    }

    /// The scored value for the report's text: the shared one, or the range over the
    /// diverged runs.
    pub fn describe(&self) -> String {
        if let Some(w) = self.uniform {
            return fmt_plain(w);
        }
        let (lo, hi) = self
            .by_run
            .values()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &w| {
                (a.min(w), b.max(w))
            });
        format!(
            "{} to {}, each run its own environment's",
            fmt_plain(lo),
            fmt_plain(hi)
        )
    }
}

/// How diverged runs are scored under `--diverged worst`: `given` (`--worst-return`), for
/// every run; otherwise each run's own worst possible return
/// ([`crate::config::RunConfig::worst_return`], by its configuration in `DIR/grid.yaml`),
/// so a run is never scored with another environment's or another `fall_penalty`'s bound.
/// A dataset without a readable grid.yaml (written by another tool) records its minimum possible
/// return in `rsem.config` (`min_return`, top level or `base`) or is cart-pole's (0);
/// without either this is an error rather than a silent guess.
pub fn worst_returns(ds: &Dataset, given: Option<f64>) -> Result<Worst> {
    if let Some(w) = given {
        return Ok(Worst::uniform(w, ds));
    }
    // A grid.yaml that is not rsem's (a dataset written by another tool may have its own)
    // leaves the dataset-wide fallbacks below, which name the environment's bound or fail.
    if let Ok(Some((_, grid))) = crate::store::read_grid_yaml(&ds.dir) {
        let mut by_run = HashMap::new();
        let mut episodes = HashMap::new();
        let mut all: Option<(f64, bool)> = None;
        let diverged: HashSet<u64> = ds.diverged.iter().map(|d| d.run_id).collect();
        for r in grid.runs() {
            let w = r.config.worst_return();
            all = match all {
                None => Some((w, true)),
                Some((v, same)) => Some((v, same && v == w)),
            };
            if diverged.contains(&r.run_id) {
                by_run.insert(r.run_id, w);
                episodes.insert(r.run_id, r.config.test_episodes as usize);
            }
        }
        if let Some(d) = ds.diverged.iter().find(|d| !by_run.contains_key(&d.run_id)) {
            bail!(
                "{}: diverged run {} is not a run of the dataset's grid.yaml",
                ds.dir.display(),
                d.run_id
            );
        }
        return Ok(Worst {
            by_run,
            episodes,
            uniform: all.and_then(|(v, same)| same.then_some(v)),
        });
    }
    let recorded = ds.config.as_ref().and_then(|c| {
        c.get("min_return")
            .or(c.get("base").and_then(|b| b.get("min_return")))
            .and_then(|v| v.as_f64())
    });
    if let Some(w) = recorded {
        return Ok(Worst::uniform(w, ds));
    }
    if ds.is_cartpole() {
        return Ok(Worst::uniform(0.0, ds));
    }
    bail!(
        "{}: the worst possible return of environment `{}` is unknown: pass --worst-return \
         VALUE or --diverged drop",
        ds.dir.display(),
        ds.env_name().unwrap_or_default()
    )
}

/// A dataset whose runs trained on different environments cannot be reported as one:
/// their returns are in different units and bounds, and one `--threshold` cannot count the
/// failures of both. Refused (exit 2), naming the environments.
pub fn check_one_environment(dir: &Path) -> Result<()> {
    let Ok(Some((_, grid))) = crate::store::read_grid_yaml(dir) else {
        return Ok(());
    };
    let mut envs: Vec<&'static str> = grid.runs().map(|r| r.config.env.as_str()).collect();
    envs.sort_unstable();
    envs.dedup();
    if envs.len() > 1 {
        return Err(crate::store::Refused(format!(
            "{}: the dataset's runs train on {} environments ({}): their returns have different \
             units and worst values, and one --threshold cannot count failures in both; run \
             one grid per environment and report each dataset on its own",
            dir.display(),
            envs.len(),
            envs.join(", ")
        ))
        .into());
    }
    Ok(())
}
