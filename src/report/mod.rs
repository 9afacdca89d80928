//! Reporting: statistics on per-seed test returns and the figures built
//! from them (`rsem report DIR`).
//!
//! * [`stats`] — pure order statistics (σ-quantile, moving quantile, CVaR,
//!   IQM, …) and seed-level bootstrap confidence intervals.
//! * [`plot`] — PNG + SVG figures (moving tail quantile, lower-tail ECDF,
//!   training curves, statistic vs parameter) drawn with plotters and an
//!   embedded DejaVu Sans font.
//! * [`load`] — streaming loader of a dataset directory.
//! * [`table`] — per-run statistics, across-seed aggregation, paired
//!   comparisons with β = 0, and the printed / CSV / JSON tables.
//! * [`render`] — the figures and `report.md`.
//! * [`worst`] — how diverged runs are scored (each by its own worst return).
//!
//! # Input
//!
//! A dataset directory written by the sweep: `test_returns/*.parquet` (one
//! row per test episode: `run_id`, one column per grid axis, `model`,
//! `model_length`, `model_masspole`, `model_masscart`, `model_force_mag`,
//! `test_episode`, `return`, `length`), optionally `train_curves/*.parquet`
//! (`run_id`, axes, `episode`, `return`, `length`) and `runs.parquet` /
//! `runs/*.parquet` (`run_id`, axes, `status`, …). Every file's footer has the
//! key `rsem.axes` (JSON list of axis names, grid order). Rows may be in any
//! order and any part file; a run's test returns are ordered by
//! `test_episode`, its training returns by `episode`. Runs with status
//! `diverged` have no test returns: with `--diverged worst` (default) each
//! enters its group as the worst possible outcome ([`worst_returns`] on
//! every test episode, under every test model) so paired comparisons keep
//! every seed; with `--diverged drop` it is only counted (`n_diverged`).
//!
//! # What is computed
//!
//! **Groups.** By default every axis except `seed` (usually β alone);
//! `--by AXIS…` picks the grouping axes. When the test returns hold more than
//! one test model, the model is always a grouping dimension. The runs in a
//! group are the resampling units ("seeds"); the pairing key of a run is its
//! value on every non-grouping axis (just `seed` with the default grouping).
//!
//! **Per run** (over its test returns under one model; `n` of them):
//! `quantile` = σ-quantile ([`stats::sigma_quantile`], the `floor(σn)+1`-th
//! smallest), `cvar` = mean of the worst `max(1, ceil(σn))` returns,
//! `mean`, `median`, `iqm` (25 % trimmed mean), `count_below` / `frac_below`
//! = number / fraction of returns strictly below `--threshold`,
//! `moving_quantile_mean` = mean of the moving-window σ-quantile curve
//! ([`stats::moving_quantile`], windows of `--window` consecutive test
//! episodes), `ce` = certainty equivalent (1/β)·log mean e^{βR} at the
//! run's own β (paper eq. 3 with the sample mean;
//! [`stats::certainty_equivalent`]), `ce_{b}` = the same at each `--ce-beta`
//! value b, `variance` (n − 1) and `std`.
//!
//! **Multiplicity.** Each paired Δ has a two-sided bootstrap p-value
//! `2·min(P(Δ* ≤ 0), P(Δ* ≥ 0))` from the same replicates as its CI, Holm-
//! adjusted over the comparisons of its table ([`stats::holm`]).
//!
//! **Per group**: the mean over seeds of each statistic with a 95 %
//! percentile bootstrap interval (seeds resampled with replacement,
//! `bootstrap_reps` replicates, each group with its own stream derived from
//! `bootstrap_seed` and the group label; all statistics of a group share the
//! same resamples). For β ≠ 0 groups, the paired difference
//! `Δ = stat(β) − stat(β = 0)` against the β = 0 group with the same other
//! key values (same model), on the seeds present in both, with a paired
//! bootstrap interval, and `p_improve` = fraction of seed pairs where the
//! β ≠ 0 run has the higher σ-quantile (ties ½), with a bootstrap interval.
//! Without any β = 0 group (or without β among the grouping axes) the paired
//! columns are omitted.
//!
//! # Outputs (in `DIR/report/`)
//!
//! * `report.md` — settings, the tables below, the figures.
//! * `summary.csv` — one row per group. Columns: the grouping axes (grouping
//!   order); with several models `model`, `model_length`, `model_masspole`,
//!   `model_masscart`, `model_force_mag`; `n_seeds`, `n_diverged`,
//!   `n_test_episodes` (fewest test episodes of a run in the group); for each
//!   statistic `{stat}_mean`, `{stat}_lo`, `{stat}_hi`; with paired columns
//!   `n_pairs`, for each statistic `{stat}_diff_mean`, `{stat}_diff_lo`,
//!   `{stat}_diff_hi`, then `p_improve`, `p_improve_lo`, `p_improve_hi`.
//!   Numbers are written at **full precision** (shortest representation that
//!   round-trips to the same `f64`); an empty field is missing / NaN (e.g.
//!   paired columns of the β = 0 group itself).
//! * `summary.json` — `{"settings": {…}, "rows": [{…}, …]}`; each row has the
//!   summary.csv columns as keys (same order), missing values are `null`.
//! * `fig-quantile*.{png,svg}`, `fig-tail*`, `fig-training*`,
//!   `fig-vs-model*` (see [`render`]).
//!
//! # Printed table format (stdout, and embedded in report.md)
//!
//! [`ReportSummary::table`] is printed verbatim:
//!
//! ```text
//! rsem report
//! sigma=0.05 window=20 threshold=150 bootstrap_reps=2000 bootstrap_seed=0 level=0.95 grouping=beta
//! runs: total=13 used=12 diverged=1 missing=0
//!
//! ### groups
//!
//! | beta | n_seeds | n_diverged | n_test_episodes | n_pairs |
//! |:---|---:|---:|---:|---:|
//! | -0.01 | 4 | 0 | 60 | 4 |
//! | 0 | 4 | 0 | 60 | ref |
//!
//! ### quantile
//!
//! 0.05-quantile of the run's test returns; mean over seeds [95% CI].
//!
//! | beta | n_seeds | quantile | diff_vs_beta0 | p_improve |
//! |:---|---:|---:|---:|---:|
//! | -0.01 | 4 | 52.25 [40.00, 63.50] | -10.00 [-20.00, 0.50] | 0.250 [0.000, 0.750] |
//! | 0 | 4 | 62.25 [55.00, 70.00] | ref | ref |
//! ```
//!
//! followed by one `### {stat}` section per statistic in the order
//! `quantile, cvar, mean, median, iqm, count_below, frac_below,
//! moving_quantile_mean`. Rules for parsing:
//!
//! * Table lines start with `| ` and cells are separated by ` | `; the second
//!   line of each table is the alignment row. Key columns come first: the
//!   grouping axes, then (with several test models) `model` (index) and
//!   `model_length`.
//! * Key values: floats in shortest round-trip form (`-0.01`, `0`, `0.5`),
//!   integers, `true`/`false`, strings verbatim.
//! * A statistic cell is `MEAN [LO, HI]`, each number printed with Python's
//!   `f"{x:.2f}"` rounding for return-valued statistics (all but
//!   `frac_below`) and `f"{x:.3f}"` for `frac_below` and `p_improve` (the
//!   `diff_vs_beta0` cell uses its statistic's precision). Rust's `{:.N}` and
//!   Python's `:.Nf` both round the exact binary value half-to-even, so an
//!   independent recomputation formats identically.
//! * `NA` = not available (NaN, no β = 0 counterpart, no common seeds);
//!   `ref` = this row is a β = 0 reference group. `diff_vs_beta0` and
//!   `p_improve` columns are present only when some group has β = 0.

pub mod chain;
pub mod load;
pub mod plot;
pub mod render;
pub mod stats;
pub mod table;
pub mod worst;

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use worst::worst_returns;

pub use table::{GroupRow, Paired};

/// Options of `rsem report`.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportOptions {
    /// Dataset directory.
    pub dir: PathBuf,
    /// Risk level σ of the tail quantile and CVaR (`--sigma`, in `[0, 1)`).
    pub sigma: f64,
    /// Moving-window length in test episodes (`--window`).
    pub window: usize,
    /// Return threshold of `count_below` / `frac_below` (`--threshold`).
    pub threshold: f64,
    /// Grouping axes (`--by`); empty = every axis except `seed`.
    pub by: Vec<String>,
    /// Bootstrap replicates per interval.
    pub bootstrap_reps: usize,
    /// Base seed of every bootstrap stream.
    pub bootstrap_seed: u64,
    /// Do not print the table to stdout (nor warnings to stderr).
    pub quiet: bool,
    /// Evaluation β values of the `ce_{b}` statistics (`--ce-beta`).
    pub ce_betas: Vec<f64>,
    /// How diverged runs enter the statistics (`--diverged`).
    pub diverged: Diverged,
    /// Worst possible return of one test episode (`--worst-return`); `None`
    /// = each run's own, see [`worst_returns`].
    pub worst_return: Option<f64>,
    /// Numeric axis of the axis figure (`--x`); `None` = β when the dataset
    /// has at least [`AUTO_AXIS_MIN`] β values.
    pub x_axis: Option<String>,
    /// Figure kinds not drawn (`--skip-figures`, names of [`FIGURE_KINDS`]): a large grid's
    /// per-facet figures (one per test model × axis value) can be left out.
    pub skip_figures: Vec<String>,
}

/// Figure kinds, as `--skip-figures` names them.
pub const FIGURE_KINDS: &[&str] = &[
    "quantile", "tail", "training", "vs-model", "axis", "heatmap",
];

impl ReportOptions {
    /// Whether figure kind `k` is drawn.
    pub fn draws(&self, k: &str) -> bool {
        !self.skip_figures.iter().any(|s| s == k)
    }
}

/// How diverged runs enter the statistics.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Diverged {
    /// Scored as the worst possible outcome: return [`worst_returns`] on
    /// every test episode, under every test model (the default), so paired
    /// comparisons keep every seed and no survivorship bias arises.
    Worst,
    /// Left out of the statistics (only counted per group).
    Drop,
}

impl Diverged {
    pub fn name(self) -> &'static str {
        match self {
            Diverged::Worst => "worst",
            Diverged::Drop => "drop",
        }
    }
}

/// Smallest number of β values for which the β axis figure is drawn
/// without `--x`.
pub const AUTO_AXIS_MIN: usize = 4;

/// The environment of a dataset, from `rsem.config` (`base.env` or `env`);
/// `None` (no such key) means cart-pole, the only environment before the key
/// existed.
fn env_name(ds: &load::Dataset) -> Option<String> {
    let c = ds.config.as_ref()?;
    c.get("base")
        .and_then(|b| b.get("env"))
        .or(c.get("env"))
        .and_then(|v| v.as_str())
        .map(str::to_string)
}

/// Whether the dataset's environment is cart-pole (reward +1 per step, so a
/// return is an episode length in steps).
pub fn is_cartpole(ds: &load::Dataset) -> bool {
    env_name(ds).is_none_or(|e| {
        let e = e.to_ascii_lowercase().replace(['-', '_'], "");
        e == "cartpole" || e.starts_with("cartpolev")
    })
}

/// Unit of a return in axis labels: `steps` for cart-pole, none otherwise.
pub fn return_unit(ds: &load::Dataset) -> &'static str {
    if is_cartpole(ds) {
        "steps"
    } else {
        ""
    }
}

impl Default for ReportOptions {
    fn default() -> Self {
        ReportOptions {
            dir: PathBuf::from("."),
            sigma: 0.05,
            window: 20,
            threshold: 150.0,
            by: Vec::new(),
            bootstrap_reps: 2000,
            bootstrap_seed: 0,
            quiet: false,
            ce_betas: vec![-0.01, 0.01],
            diverged: Diverged::Worst,
            worst_return: None,
            x_axis: None,
            skip_figures: Vec::new(),
        }
    }
}

/// What [`run_report`] produced.
#[derive(Debug, Clone)]
pub struct ReportSummary {
    /// `DIR/report`.
    pub out_dir: PathBuf,
    pub report_md: PathBuf,
    pub summary_csv: PathBuf,
    pub summary_json: PathBuf,
    /// Figure PNG paths (each has an SVG next to it).
    pub figures: Vec<PathBuf>,
    /// The text printed to stdout (settings lines and tables).
    pub table: String,
    /// One row per group, in table order.
    pub rows: Vec<GroupRow>,
    /// Grouping axes used (without the model dimension).
    pub grouping: Vec<String>,
    /// Whether the test model is a grouping dimension.
    pub by_model: bool,
    /// Runs in the dataset (used + diverged + missing).
    pub n_runs: usize,
    /// Runs with test data that entered the statistics.
    pub n_used: usize,
    /// Runs with status `diverged` (skipped).
    pub n_diverged: usize,
    /// Runs with status `ok` but no test returns.
    pub n_missing: usize,
    /// Warnings (also printed to stderr unless quiet).
    pub warnings: Vec<String>,
}

fn validate(opts: &ReportOptions) -> Result<()> {
    if !(0.0..1.0).contains(&opts.sigma) {
        bail!("--sigma must lie in [0, 1), got {}", opts.sigma);
    }
    if opts.window == 0 {
        bail!("--window must be at least 1");
    }
    if !opts.threshold.is_finite() {
        bail!("--threshold must be finite, got {}", opts.threshold);
    }
    if let Some(b) = opts.ce_betas.iter().find(|b| !b.is_finite()) {
        bail!("--ce-beta values must be finite, got {b}");
    }
    let mut seen = opts.ce_betas.clone();
    seen.sort_by(f64::total_cmp);
    if seen.windows(2).any(|w| w[0] == w[1]) {
        bail!("--ce-beta lists a value twice");
    }
    if let Some(w) = opts.worst_return.filter(|w| !w.is_finite()) {
        bail!("--worst-return must be finite, got {w}");
    }
    Ok(())
}

/// The header lines of the printed table.
fn header(
    opts: &ReportOptions,
    grouping: &table::Grouping,
    s: &ReportSummary,
    worst: Option<&worst::Worst>,
) -> String {
    let mut gr = if grouping.axes.is_empty() {
        "none".to_string()
    } else {
        grouping.axes.join(",")
    };
    if grouping.by_model {
        gr.push_str(",model");
    }
    format!(
        "rsem report\nsigma={} window={} threshold={} bootstrap_reps={} bootstrap_seed={} \
         level={} grouping={gr}\nruns: total={} used={} diverged={} missing={}\n{}",
        table::fmt_plain(opts.sigma),
        opts.window,
        table::fmt_plain(opts.threshold),
        opts.bootstrap_reps,
        opts.bootstrap_seed,
        table::LEVEL,
        s.n_runs,
        s.n_used,
        s.n_diverged,
        s.n_missing,
        diverged_line(opts, worst)
    )
}

/// The header line saying how diverged runs are scored.
fn diverged_line(opts: &ReportOptions, worst: Option<&worst::Worst>) -> String {
    let ce: Vec<String> = opts.ce_betas.iter().map(|b| table::fmt_plain(*b)).collect();
    let d = match (opts.diverged, worst) {
        (Diverged::Worst, Some(w)) => {
            format!("worst (return {} per test episode)", w.describe())
        }
        (Diverged::Worst, None) => "worst (no diverged runs)".to_string(),
        (Diverged::Drop, _) => "drop (left out, counted per group)".to_string(),
    };
    format!("diverged={d} ce_beta={}\n", ce.join(","))
}

/// Run `rsem report`: load `opts.dir`, compute the statistics, write
/// `DIR/report/{report.md, summary.csv, summary.json, fig-*.png, fig-*.svg}`
/// and print the table (unless `opts.quiet`).
/// "dataset incomplete: …" when `DIR/grid.yaml` and `DIR/manifest/` say runs are missing
/// (the report still covers the committed ones).
fn incomplete_warning(dir: &Path) -> Option<String> {
    if !dir.join("manifest").is_dir() {
        return None;
    }
    let (_, grid) = crate::store::read_grid_yaml(dir).ok()??;
    let entries = crate::store::read_manifest(dir).ok()?;
    let c = crate::store::Completeness::of(&grid, &entries);
    if c.missing.is_empty() {
        return None;
    }
    let mut by = String::new();
    for &n in &c.shard_ns {
        let parts: Vec<String> = c
            .missing_by_shard(n)
            .iter()
            .map(|(i, k)| format!("{i}/{n}: {k}"))
            .collect();
        by.push_str(&format!(
            "; missing by shard (of {n}): {}",
            parts.join(", ")
        ));
    }
    Some(format!(
        "dataset incomplete: {} of {} runs not committed yet{by}; this report covers the \
         committed runs only (`rsem status {}` says how to complete it)",
        c.missing.len(),
        c.total,
        dir.display()
    ))
}

pub fn run_report(opts: &ReportOptions) -> Result<ReportSummary> {
    validate(opts)?;
    worst::check_one_environment(&opts.dir)?;
    let ds = load::load(&opts.dir)?;
    let grouping = table::grouping(&ds, &opts.by, opts.x_axis.as_deref())?;
    let worst = match opts.diverged {
        Diverged::Worst if !ds.diverged.is_empty() => Some(worst_returns(&ds, opts.worst_return)?),
        Diverged::Worst => worst_returns(&ds, opts.worst_return).ok(),
        Diverged::Drop => None,
    };
    let worst = worst.as_ref();
    let stats_list = table::stat_list(opts);
    let groups = table::build_groups(&ds, &grouping, opts, &stats_list, worst);
    let rows = table::aggregate(&groups, &grouping, opts, stats_list.len());

    let mut warnings = Vec::new();
    if !ds.has_runs_table {
        warnings.push(format!(
            "{}: no runs.parquet or runs/*.parquet: diverged runs cannot be identified",
            ds.dir.display()
        ));
    }
    if !ds.has_train_curves {
        warnings.push(format!(
            "{}: no train_curves/*.parquet: the training figure is skipped",
            ds.dir.display()
        ));
    }
    if !ds.missing.is_empty() {
        warnings.push(format!(
            "{} run(s) with status ok have no test returns (run_id {})",
            ds.missing.len(),
            ds.missing
                .iter()
                .take(10)
                .map(|r| r.run_id.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    if let Some(w) = incomplete_warning(&opts.dir) {
        warnings.push(w);
    }
    if ds.orphan_parts > 0 {
        warnings.push(format!(
            "{} part file(s) without an entry in {} were ignored (uncommitted or \
             interrupted writes)",
            ds.orphan_parts,
            ds.dir.join("manifest").display()
        ));
    }
    let unplaced = ds.diverged.iter().filter(|d| d.axes.is_none()).count();
    if unplaced > 0 {
        warnings.push(format!(
            "{unplaced} diverged run(s) have no axis values in the runs table or train \
             curves: counted in the total only, not per group"
        ));
    }
    if ds.inexact_values > 0 {
        warnings.push(format!(
            "{} return value(s) are not exactly representable as f32 and were rounded \
             (relative error < 6e-8)",
            ds.inexact_values
        ));
    }
    let lengths: Vec<usize> = rows.iter().map(|r| r.n_test_episodes).collect();
    if lengths.iter().any(|&n| n > 0 && n < opts.window) {
        warnings.push(format!(
            "some runs have fewer test episodes than --window {}: their moving quantile is NA",
            opts.window
        ));
    }

    let out_dir = opts.dir.join("report");
    std::fs::create_dir_all(&out_dir)
        .with_context(|| format!("cannot create {}", out_dir.display()))?;

    let mut summary = ReportSummary {
        report_md: out_dir.join("report.md"),
        summary_csv: out_dir.join("summary.csv"),
        summary_json: out_dir.join("summary.json"),
        out_dir,
        figures: Vec::new(),
        table: String::new(),
        rows,
        grouping: grouping.axes.clone(),
        by_model: grouping.by_model,
        n_used: ds.runs.len(),
        n_diverged: ds.diverged.len(),
        n_missing: ds.missing.len(),
        n_runs: ds.runs.len() + ds.diverged.len() + ds.missing.len(),
        warnings,
    };
    let tables = table::render_tables(&summary.rows, &grouping, opts, &stats_list);
    summary.table = format!("{}\n{}", header(opts, &grouping, &summary, worst), tables);

    let write = |path: &PathBuf, text: &str| -> Result<()> {
        std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
    };
    write(
        &summary.summary_csv,
        &table::summary_csv(&summary.rows, &grouping, &stats_list),
    )?;
    let settings = render::settings_json(opts, &ds, &grouping, &summary, worst);
    let json_rows = table::summary_json_rows(&summary.rows, &grouping, &stats_list);
    let json = format!(
        "{{\n\"settings\": {},\n\"rows\": [\n{}\n]\n}}\n",
        settings,
        json_rows.join(",\n")
    );
    write(&summary.summary_json, &json)?;

    let figs = render::figures(
        &ds,
        &grouping,
        &groups,
        &summary.rows,
        opts,
        &stats_list,
        worst,
        &summary.out_dir,
    )?;
    summary.figures = figs.iter().map(|f| f.png.clone()).collect();
    let mut md = render::report_md(opts, &ds, &grouping, &summary, &tables, &figs, worst);
    if let Some(c) = chain::learned_vs_exact(&ds, opts, &summary.out_dir)? {
        md.push('\n');
        md.push_str(&c.md);
        summary.table.push('\n');
        summary.table.push_str(&c.md);
        summary
            .figures
            .extend(c.figures.iter().map(|f| f.0.clone()));
    }
    write(&summary.report_md, &md)?;

    if !opts.quiet {
        // A closed stdout (`| head`) is not an error of the report, which is on disk.
        let _ = std::io::Write::write_all(&mut std::io::stdout(), summary.table.as_bytes());
        for w in &summary.warnings {
            eprintln!("warning: {w}");
        }
        eprintln!("report written to {}", summary.report_md.display());
    }
    Ok(summary)
}
