//! The sweep engine: runs of a grid → SIMD packs → rayon work-stealing → the dataset.
//!
//! The scheduler decides only *where and when* a run executes, never *what* it computes:
//! a run's record is a pure function of its configuration (its lane in a pack does not
//! matter, see [`crate::em`]), so the dataset is identical for any `--threads`, any
//! sharding, and after any interruption and resume.
//!
//! Flow: select the runs of this shard that are not committed yet → group them into packs
//! of runs that share everything but seed and β → train and test each pack on the rayon
//! pool → stream finished records through a bounded channel to this thread, which commits
//! them to the [`Dataset`] in batches (so memory stays flat however large the grid).

use crate::config::Status;
use crate::em::{train_pack, Agent, LANES};
use crate::evaluate::test_pack;
use crate::grid::{Grid, RunSpec};
use crate::record::RunRecord;
use crate::store::Dataset;
use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

/// How progress is shown on stderr.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Progress {
    /// An indicatif bar (stderr is a terminal).
    Bar,
    /// A plain line every few seconds (stderr is a file or pipe, e.g. CI or SLURM logs).
    Log,
    Quiet,
}

#[derive(Clone, Debug)]
pub struct SweepOptions {
    pub out: PathBuf,
    pub threads: usize,
    /// Run only runs with `run_id % n == i`.
    pub shard: Option<(u64, u64)>,
    pub force: bool,
    pub progress: Progress,
    /// Commit at least this often (runs) …
    pub commit_runs: usize,
    /// … or this often (time), whichever comes first.
    pub commit_every: Duration,
}

impl SweepOptions {
    /// Defaults; `RSEM_COMMIT_RUNS` overrides how many runs a commit batches (tests use
    /// small values to exercise interruption between many commits).
    pub fn new(out: PathBuf) -> Self {
        let commit_runs = std::env::var("RSEM_COMMIT_RUNS")
            .ok()
            .and_then(|v| v.parse().ok())
            .filter(|&n: &usize| n > 0)
            .unwrap_or(256);
        SweepOptions {
            out,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
            shard: None,
            force: false,
            progress: Progress::Quiet,
            commit_runs,
            commit_every: Duration::from_secs(5),
        }
    }
}

#[derive(Clone, Debug, Default)]
pub struct SweepSummary {
    /// Runs in this shard.
    pub shard_runs: u64,
    /// Of those, already committed before this invocation.
    pub skipped: u64,
    /// Committed by this invocation.
    pub committed: u64,
    pub diverged: u64,
    pub env_steps: u64,
    pub wall_s: f64,
    /// Stopped early by Ctrl-C.
    pub interrupted: bool,
    /// Every run of the whole grid is committed.
    pub complete: bool,
    pub lanes: usize,
    pub packs: usize,
}

/// Lanes per pack: the widest that still leaves ≥ 4 packs per thread (so work-stealing
/// can balance, and a big machine is not idle on a small grid).
pub fn pack_width(runs: usize, threads: usize) -> usize {
    for l in [LANES, 8, 4, 2] {
        if runs.div_ceil(l) >= 4 * threads {
            return l;
        }
    }
    1
}

/// Group runs into packs of at most `width` runs sharing a pack key, in run_id order.
pub fn make_packs(runs: Vec<RunSpec>, width: usize) -> Vec<Vec<RunSpec>> {
    let mut by_key: BTreeMap<String, Vec<RunSpec>> = BTreeMap::new();
    let mut order: Vec<String> = Vec::new();
    for r in runs {
        let k = r.config.pack_key();
        if !by_key.contains_key(&k) {
            order.push(k.clone());
        }
        by_key.entry(k).or_default().push(r);
    }
    let mut packs = Vec::new();
    for k in order {
        let rs = by_key.remove(&k).expect("key present");
        let mut it = rs.into_iter().peekable();
        while it.peek().is_some() {
            packs.push(it.by_ref().take(width).collect());
        }
    }
    packs
}

/// Train and test one pack; the records are independent of the pack's composition.
pub fn run_pack(specs: &[RunSpec], width: usize) -> Vec<RunRecord> {
    match width {
        16 => run_pack_l::<16>(specs),
        8 => run_pack_l::<8>(specs),
        4 => run_pack_l::<4>(specs),
        2 => run_pack_l::<2>(specs),
        _ => specs
            .iter()
            .flat_map(|s| run_pack_l::<1>(std::slice::from_ref(s)))
            .collect(),
    }
}

fn run_pack_l<const L: usize>(specs: &[RunSpec]) -> Vec<RunRecord> {
    let t0 = Instant::now();
    let cfg = &specs[0].config;
    let agents: Vec<Agent> = specs
        .iter()
        .map(|s| Agent {
            seed: s.config.seed,
            beta: s.config.beta,
        })
        .collect();
    let outs = train_pack::<L>(cfg, &agents);
    let ok: Vec<usize> = (0..outs.len())
        .filter(|&i| outs[i].status == Status::Ok)
        .collect();
    let mut tests: Vec<Vec<Vec<u32>>> = vec![Vec::new(); outs.len()];
    let mut test_steps = vec![0u64; outs.len()];
    if !ok.is_empty() {
        let params: Vec<Vec<f64>> = ok.iter().map(|&i| outs[i].params.clone()).collect();
        let seeds: Vec<u64> = ok.iter().map(|&i| agents[i].seed).collect();
        for model in &cfg.test_models {
            let (lens, _) = test_pack::<L>(
                cfg.hidden as usize,
                &params,
                &seeds,
                model,
                cfg.test_episodes,
                cfg.max_steps,
                cfg.test_greedy,
            );
            for (j, &i) in ok.iter().enumerate() {
                test_steps[i] += lens[j].iter().map(|&v| v as u64).sum::<u64>();
                tests[i].push(lens[j].clone());
            }
        }
    }
    let wall = t0.elapsed().as_secs_f64() / specs.len() as f64;
    specs
        .iter()
        .zip(outs)
        .zip(tests)
        .zip(test_steps)
        .map(|(((s, o), t), ts)| RunRecord {
            run_id: s.run_id,
            axis_values: s.axis_values.clone(),
            config: s.config.clone(),
            status: o.status,
            train_lengths: o.lengths,
            test_lengths: t,
            train_env_steps: o.env_steps,
            test_env_steps: ts,
            wall_s: wall,
        })
        .collect()
}

struct Reporter {
    mode: Progress,
    bar: Option<ProgressBar>,
    total: u64,
    done: u64,
    steps: u64,
    t0: Instant,
    last_log: Instant,
}

impl Reporter {
    fn new(mode: Progress, total: u64) -> Self {
        let bar = (mode == Progress::Bar).then(|| {
            let b = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
            b.set_style(
                ProgressStyle::with_template(
                    "{spinner} [{elapsed_precise}] {bar:36.cyan/blue} {pos}/{len} runs  ETA {eta}  {msg}",
                )
                .expect("valid template"),
            );
            b.enable_steady_tick(Duration::from_millis(200));
            b
        });
        let now = Instant::now();
        Reporter {
            mode,
            bar,
            total,
            done: 0,
            steps: 0,
            t0: now,
            last_log: now,
        }
    }

    fn rate(&self) -> f64 {
        self.steps as f64 / self.t0.elapsed().as_secs_f64().max(1e-9)
    }

    fn advance(&mut self, runs: u64, steps: u64) {
        self.done += runs;
        self.steps += steps;
        let msg = format!("{:.2}M env-steps/s", self.rate() / 1e6);
        match self.mode {
            Progress::Bar => {
                let b = self.bar.as_ref().expect("bar");
                b.set_position(self.done);
                b.set_message(msg);
            }
            Progress::Log => {
                if self.last_log.elapsed() >= Duration::from_secs(10) || self.done == self.total {
                    self.last_log = Instant::now();
                    let el = self.t0.elapsed().as_secs_f64();
                    let eta = if self.done > 0 {
                        el / self.done as f64 * (self.total - self.done) as f64
                    } else {
                        f64::NAN
                    };
                    eprintln!(
                        "[rsem] {}/{} runs  elapsed {el:.1}s  ETA {eta:.0}s  {msg}",
                        self.done, self.total
                    );
                }
            }
            Progress::Quiet => {}
        }
    }

    fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish();
        }
    }
}

/// Run (or resume) the sweep of `grid` into `opts.out`. `cancel` stops it cleanly:
/// packs not started are skipped, finished runs are committed.
pub fn run_sweep(
    grid: &Grid,
    opts: &SweepOptions,
    cancel: Arc<AtomicBool>,
) -> Result<SweepSummary> {
    let t0 = Instant::now();
    let ds = Dataset::open(&opts.out, grid, opts.force)?;
    let done = ds.committed()?;
    let shard_label = match opts.shard {
        Some((i, n)) => format!("{i}/{n}"),
        None => "all".to_string(),
    };
    let in_shard = |id: u64| opts.shard.is_none_or(|(i, n)| id % n == i);
    let mut summary = SweepSummary::default();
    let mut todo = Vec::new();
    for r in grid.runs() {
        if !in_shard(r.run_id) {
            continue;
        }
        summary.shard_runs += 1;
        if done.contains_key(&r.run_id) {
            summary.skipped += 1;
        } else {
            todo.push(r);
        }
    }
    let threads = opts.threads.max(1);
    let width = pack_width(todo.len(), threads);
    let packs = make_packs(todo, width);
    summary.lanes = width;
    summary.packs = packs.len();
    let pending: u64 = packs.iter().map(|p| p.len() as u64).sum();
    let mut rep = Reporter::new(opts.progress, pending);

    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("cannot start the thread pool")?;
    // Bounded: if the disk is slow, workers wait instead of piling records up in memory.
    let (tx, rx) = mpsc::sync_channel::<Vec<RunRecord>>(2 * threads);
    let stop = cancel.clone();
    let worker = std::thread::spawn(move || {
        pool.install(|| {
            packs.into_par_iter().for_each_with(tx, |tx, pack| {
                if stop.load(Ordering::SeqCst) {
                    return;
                }
                let recs = run_pack(&pack, width);
                // The receiver only hangs up on a write error; then there is nothing to do.
                let _ = tx.send(recs);
            })
        })
    });

    let mut buf: Vec<RunRecord> = Vec::new();
    let mut last_commit = Instant::now();
    let mut result: Result<()> = Ok(());
    for recs in rx.iter() {
        let steps: u64 = recs
            .iter()
            .map(|r| r.train_env_steps + r.test_env_steps)
            .sum();
        summary.env_steps += steps;
        summary.diverged += recs.iter().filter(|r| r.status == Status::Diverged).count() as u64;
        rep.advance(recs.len() as u64, steps);
        buf.extend(recs);
        if buf.len() >= opts.commit_runs || last_commit.elapsed() >= opts.commit_every {
            match ds.commit(&buf, &shard_label) {
                Ok(n) => summary.committed += n as u64,
                Err(e) => {
                    // Stop the workers; what was committed stays valid.
                    cancel.store(true, Ordering::SeqCst);
                    result = Err(e);
                    break;
                }
            }
            buf.clear();
            last_commit = Instant::now();
        }
    }
    drop(rx);
    worker.join().expect("worker thread panicked");
    rep.finish();
    result?;
    summary.committed += ds.commit(&buf, &shard_label)? as u64;
    summary.interrupted = cancel.load(Ordering::SeqCst);
    summary.complete = ds.finalize()?;
    summary.wall_s = t0.elapsed().as_secs_f64();
    Ok(summary)
}
