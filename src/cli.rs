//! Command-line interface: `rsem run | grid | status | report`.
//!
//! Exit status: 0 done, 1 failure while running (I/O, a full disk…), 2 bad input (a grid
//! or option that does not validate; nothing is run or written), 3 `status` found the
//! dataset incomplete or inconsistent, 130 stopped by Ctrl-C (finished runs committed).

use crate::grid::{parse_shard, Grid, GridError};
use crate::report::{run_report, Diverged, ReportOptions};
use crate::store::read_manifest;
use crate::sweep::{run_sweep, Progress, SweepOptions};
use clap::{Parser, Subcommand};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

const RUN_EXAMPLES: &str = "\
Examples:
  rsem run                                   # the paper sweep (built in) into results/paper
  rsem run experiments/smoke.yaml --threads 2
  rsem run grid.yaml --out /scratch/d --shard 3/16   # one of 16 shards (e.g. a SLURM array task)
  rsem run grid.yaml --out d                 # again: resumes, skipping committed runs";

#[derive(Parser, Debug)]
#[command(
    name = "rsem",
    version,
    about = "Risk-sensitive REINFORCE as Monte-Carlo EM: parallel sweeps, Parquet datasets, tail reports"
)]
pub struct Cli {
    #[command(subcommand)]
    pub cmd: Cmd,
}

#[derive(Subcommand, Debug)]
pub enum Cmd {
    /// Run (or resume) a sweep into a Parquet dataset.
    #[command(after_help = RUN_EXAMPLES)]
    Run {
        /// Grid YAML; the built-in paper grid (experiments/paper.yaml) if omitted.
        grid: Option<PathBuf>,
        /// Output directory [default: results/GRID_NAME].
        #[arg(long)]
        out: Option<PathBuf>,
        /// Worker threads [default: all cores].
        #[arg(long)]
        threads: Option<usize>,
        /// Run only shard I of N (runs with run_id % N == I), e.g. 0/4.
        #[arg(long, value_name = "I/N")]
        shard: Option<String>,
        /// Delete the dataset in --out (of this grid or another) and start afresh.
        #[arg(long)]
        force: bool,
        /// No progress output.
        #[arg(long)]
        quiet: bool,
    },
    /// Validate a grid and print its runs and axes; runs nothing.
    #[command(after_help = "Example:\n  rsem grid experiments/paper.yaml")]
    Grid {
        /// Grid YAML; the built-in paper grid if omitted.
        grid: Option<PathBuf>,
    },
    /// Which runs of a dataset are committed, missing or duplicated. Exit 0 only when
    /// complete and consistent.
    #[command(after_help = "Example:\n  rsem status results/paper")]
    Status {
        dir: PathBuf,
        /// The grid the dataset should hold [default: DIR/grid.yaml].
        grid: Option<PathBuf>,
    },
    /// Tail statistics with bootstrap CIs, tables and figures into DIR/report/.
    #[command(
        after_help = "Example:\n  rsem report results/paper --sigma 0.05 --window 20 --threshold 150"
    )]
    Report {
        dir: PathBuf,
        /// Tail level σ of the σ-quantile and CVaR.
        #[arg(long, default_value_t = 0.05)]
        sigma: f64,
        /// Moving window over test runs (the paper's Fig. 2 uses 20).
        #[arg(long, default_value_t = 20)]
        window: usize,
        /// Count test runs with return strictly below this.
        #[arg(long, default_value_t = 150.0, allow_hyphen_values = true)]
        threshold: f64,
        /// Group by these axes [default: every axis but seed].
        #[arg(long, num_args = 1..)]
        by: Vec<String>,
        /// Bootstrap resamples.
        #[arg(long, default_value_t = 2000)]
        reps: usize,
        /// Evaluation β values of the certainty equivalents `ce_{b}` (comma list).
        #[arg(
            long,
            value_delimiter = ',',
            allow_hyphen_values = true,
            default_value = "-0.01,0.01"
        )]
        ce_beta: Vec<f64>,
        /// Diverged runs: `worst` scores them as the worst possible return on every test
        /// episode (kept in every pairing); `drop` leaves them out (counted only).
        #[arg(long, default_value = "worst", value_parser = ["worst", "drop"])]
        diverged: String,
        /// Worst possible return of one episode [default: the environment's; 0 for cart-pole].
        #[arg(long, allow_hyphen_values = true)]
        worst_return: Option<f64>,
        /// Numeric axis of the tail-statistics-vs-axis figure (lines: the other grouping
        /// axes) [default: beta when it has ≥ 4 values].
        #[arg(long)]
        x: Option<String>,
        #[arg(long)]
        quiet: bool,
    },
}

/// An error with its exit status.
pub struct Failure {
    pub code: i32,
    pub msg: String,
}

fn bad_input(msg: impl ToString) -> Failure {
    Failure {
        code: 2,
        msg: msg.to_string(),
    }
}

fn failure(e: anyhow::Error) -> Failure {
    Failure {
        code: 1,
        msg: format!("{e:#}"),
    }
}

fn load_grid(path: Option<&Path>) -> Result<Grid, GridError> {
    match path {
        Some(p) => Grid::load(p),
        None => Ok(Grid::paper()),
    }
}

/// Run the parsed command; returns the exit status.
pub fn run(cli: Cli) -> Result<i32, Failure> {
    match cli.cmd {
        Cmd::Run {
            grid,
            out,
            threads,
            shard,
            force,
            quiet,
        } => {
            let grid = load_grid(grid.as_deref()).map_err(bad_input)?;
            let shard = shard
                .as_deref()
                .map(parse_shard)
                .transpose()
                .map_err(bad_input)?;
            if threads == Some(0) {
                return Err(bad_input("--threads 0: need at least one thread"));
            }
            let out = out.unwrap_or_else(|| PathBuf::from("results").join(&grid.name));
            let mut opts = SweepOptions::new(out.clone());
            if let Some(t) = threads {
                opts.threads = t;
            }
            opts.shard = shard;
            opts.force = force;
            opts.progress = if quiet {
                Progress::Quiet
            } else if std::io::stderr().is_terminal() {
                Progress::Bar
            } else {
                Progress::Log
            };
            let cancel = Arc::new(AtomicBool::new(false));
            let c = cancel.clone();
            // Ctrl-C and SIGTERM (what SLURM sends on scancel, time limits and preemption)
            // stop cleanly; a second one exits at once. Committed parts stay valid either way.
            let _ = ctrlc::set_handler(move || {
                if c.swap(true, Ordering::SeqCst) {
                    std::process::exit(130);
                }
                eprintln!("[rsem] interrupted: finishing runs in flight, committing them, then stopping (again to abort)");
            });
            let s = run_sweep(&grid, &opts, cancel).map_err(failure)?;
            if !quiet {
                eprintln!(
                    "[rsem] {}: {} runs in {}, {} already committed, {} committed now ({} diverged); \
                     {:.1}M env-steps in {:.2}s ({:.2}M/s, {} threads, {} packs of ≤{} lanes); dataset {}",
                    grid.name,
                    s.shard_runs,
                    if shard.is_some() { "this shard" } else { "the grid" },
                    s.skipped,
                    s.committed,
                    s.diverged,
                    s.env_steps as f64 / 1e6,
                    s.wall_s,
                    s.env_steps as f64 / 1e6 / s.wall_s.max(1e-9),
                    opts.threads,
                    s.packs,
                    s.lanes,
                    if s.complete { "complete" } else { "incomplete" },
                );
                eprintln!("[rsem] output: {}", out.display());
            }
            Ok(if s.interrupted { 130 } else { 0 })
        }
        Cmd::Grid { grid } => {
            let g = load_grid(grid.as_deref()).map_err(bad_input)?;
            println!("grid `{}`: {} runs", g.name, g.n_runs());
            for (k, v) in &g.axes {
                let vals: Vec<String> = v.iter().map(|x| x.to_string()).collect();
                println!("  {k}: {} values [{}]", v.len(), vals.join(", "));
            }
            let s = &g.seeds;
            let contiguous = s.windows(2).all(|w| w[1] == w[0] + 1);
            if contiguous && s.len() > 3 {
                println!("  seeds: {} values [{}..{}]", s.len(), s[0], s[s.len() - 1]);
            } else {
                println!("  seeds: {} values {:?}", s.len(), s);
            }
            println!(
                "  test: {} episodes × {} model(s), {}",
                g.base.test_episodes,
                g.base.test_models.len(),
                if g.base.test_greedy {
                    "greedy"
                } else {
                    "sampled actions"
                }
            );
            Ok(0)
        }
        Cmd::Status { dir, grid } => status(&dir, grid.as_deref()),
        Cmd::Report {
            dir,
            sigma,
            window,
            threshold,
            by,
            reps,
            ce_beta,
            diverged,
            worst_return,
            x,
            quiet,
        } => {
            if !(0.0..1.0).contains(&sigma) || sigma.is_nan() {
                return Err(bad_input(format!("--sigma {sigma}: must be in [0, 1)")));
            }
            if window == 0 {
                return Err(bad_input("--window 0: must be at least 1"));
            }
            let opts = ReportOptions {
                dir,
                sigma,
                window,
                threshold,
                by,
                bootstrap_reps: reps,
                quiet,
                ce_betas: ce_beta,
                diverged: if diverged == "drop" {
                    Diverged::Drop
                } else {
                    Diverged::Worst
                },
                worst_return,
                x_axis: x,
                ..ReportOptions::default()
            };
            run_report(&opts).map_err(failure)?;
            Ok(0)
        }
    }
}

/// `rsem status`: committed, missing and duplicated runs; exit 0 only if complete.
fn status(dir: &Path, grid_path: Option<&Path>) -> Result<i32, Failure> {
    let own = dir.join("grid.yaml");
    if !own.exists() {
        return Err(bad_input(format!(
            "{} is not an rsem dataset (no {})",
            dir.display(),
            own.display()
        )));
    }
    let stored = Grid::load(&own).map_err(bad_input)?;
    if let Some(p) = grid_path {
        let g = Grid::load(p).map_err(bad_input)?;
        if g.resolved_yaml() != stored.resolved_yaml() {
            println!(
                "MISMATCH: {} holds grid `{}`, which differs from {}",
                dir.display(),
                stored.name,
                p.display()
            );
            return Ok(3);
        }
    }
    let entries = read_manifest(dir).map_err(failure)?;
    let mut count = std::collections::BTreeMap::<u64, u32>::new();
    let mut shard_ns = std::collections::BTreeSet::new();
    for e in &entries {
        for &id in &e.run_ids {
            *count.entry(id).or_insert(0) += 1;
        }
        if let Some((_, n)) = e.shard.split_once('/') {
            if let Ok(n) = n.parse::<u64>() {
                shard_ns.insert(n);
            }
        }
    }
    let total = stored.n_runs();
    let missing: Vec<u64> = (0..total).filter(|id| !count.contains_key(id)).collect();
    let dups: Vec<(u64, u32)> = count
        .iter()
        .filter(|(_, &c)| c > 1)
        .map(|(&i, &c)| (i, c))
        .collect();
    let unknown: Vec<u64> = count.keys().copied().filter(|&id| id >= total).collect();
    println!(
        "dataset {} (grid `{}`): {} of {} runs committed in {} parts",
        dir.display(),
        stored.name,
        count.len() - unknown.len(),
        total,
        entries.len()
    );
    let grid_arg = grid_path
        .map(|p| p.display().to_string())
        .unwrap_or_else(|| own.display().to_string());
    if !missing.is_empty() {
        println!("missing: {} runs: {}", missing.len(), id_ranges(&missing));
        for n in &shard_ns {
            let mut by_shard = std::collections::BTreeMap::<u64, usize>::new();
            for id in &missing {
                *by_shard.entry(id % n).or_insert(0) += 1;
            }
            let parts: Vec<String> = by_shard
                .iter()
                .map(|(i, c)| format!("{i}/{n}: {c}"))
                .collect();
            println!("missing by shard (of {n}): {}", parts.join(", "));
            for i in by_shard.keys() {
                println!(
                    "  rsem run {grid_arg} --out {} --shard {i}/{n}",
                    dir.display()
                );
            }
        }
        println!("to complete: rsem run {grid_arg} --out {}", dir.display());
    }
    if !dups.is_empty() {
        println!(
            "DUPLICATED: {} runs appear more than once: {:?}",
            dups.len(),
            dups
        );
    }
    if !unknown.is_empty() {
        println!(
            "INCONSISTENT: run ids outside the grid: {}",
            id_ranges(&unknown)
        );
    }
    // Part files no manifest entry names: left by a crash between the renames of a commit.
    // Readers that glob the directories would see their rows, so they make the dataset
    // inconsistent until the next `rsem run` on DIR removes them.
    let named: std::collections::HashSet<&str> = entries.iter().map(|e| e.part.as_str()).collect();
    let mut orphans = Vec::new();
    for t in crate::store::TABLES {
        if let Ok(rd) = std::fs::read_dir(dir.join(t)) {
            for e in rd.flatten() {
                let p = e.path();
                let stem = p
                    .file_stem()
                    .map(|s| s.to_string_lossy().to_string())
                    .unwrap_or_default();
                if p.extension().is_some_and(|x| x == "parquet") && !named.contains(stem.as_str()) {
                    orphans.push(p.display().to_string());
                }
            }
        }
    }
    if !orphans.is_empty() {
        println!(
            "UNCOMMITTED: {} part files without a manifest entry (a crash mid-commit; \
             `rsem run {grid_arg} --out {}` removes them): {}",
            orphans.len(),
            dir.display(),
            orphans.join(", ")
        );
    }
    let ok = missing.is_empty() && dups.is_empty() && unknown.is_empty() && orphans.is_empty();
    println!("{}", if ok { "complete" } else { "incomplete" });
    Ok(if ok { 0 } else { 3 })
}

/// "0-4, 7, 9-10" from sorted ids.
fn id_ranges(ids: &[u64]) -> String {
    let mut out = Vec::new();
    let mut i = 0;
    while i < ids.len() {
        let mut j = i;
        while j + 1 < ids.len() && ids[j + 1] == ids[j] + 1 {
            j += 1;
        }
        out.push(if i == j {
            ids[i].to_string()
        } else {
            format!("{}-{}", ids[i], ids[j])
        });
        i = j + 1;
    }
    out.join(", ")
}
