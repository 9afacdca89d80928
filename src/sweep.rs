//! The sweep engine: runs of a grid → agent queues → rayon work-stealing → the dataset.
//!
//! The scheduler decides only *where and when* a run executes, never *what* it computes:
//! a run's record is a pure function of its configuration (its lane, its queue and the
//! queue's width do not matter, see [`crate::em`] and [`crate::evaluate`]), so the dataset
//! is identical for any `--threads`, any sharding, and after any interruption and resume.
//!
//! Flow: select the runs of this shard that are not committed yet → group them by
//! [`RunConfig::pack_key`](crate::config::RunConfig::pack_key) (runs that share everything
//! but seed and β) → split each group into queues ([`make_queues`]) → each queue is one
//! rayon task: [`train_queue`] runs it through L lane slots, a lane loading the queue's
//! next agent as soon as its agent finished (the EM iterations of eqs. (7)–(9) run on each
//! lane's own clock); every L trained agents are tested with [`test_pack`] and their
//! records stream through a bounded channel to this thread, which commits them to the
//! [`Dataset`] in batches (so memory stays flat and commits stay frequent however large
//! the queues). Cancellation stops queues from loading agents; agents in flight finish
//! and are committed.
//!
//! Lane occupancy (printed in the run summary as `lane occupancy NN.N%`, and recorded in
//! runs.parquet's footer as `rsem.lane_occupancy`) counts *training* environment steps
//! only: Σ alive / Σ computed lane-steps over every queue of this invocation, where each
//! step of a queue computes L lane-steps and a lane-step is alive when it advanced some
//! agent's training episode ([`LaneSteps`]). Test episodes and M-steps are not counted.
//! The footer holds the value of the invocation that finalized the dataset (for a resumed
//! or sharded dataset: the last one, over the runs it trained; one that trained nothing
//! keeps the value already there).

use crate::config::Status;
use crate::em::{train_queue, Agent, LaneSteps, TrainOutcome, LANES};
use crate::evaluate::test_pack;
use crate::grid::{Grid, RunSpec};
use crate::record::RunRecord;
use crate::store::Dataset;
use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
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
    /// Widest queue's lane slots.
    pub lanes: usize,
    /// Queues (rayon tasks) this invocation ran.
    pub queues: usize,
    /// Training lane-steps of this invocation, summed over its queues.
    pub lane_steps: LaneSteps,
}

impl SweepSummary {
    /// Training lane occupancy of this invocation: Σ alive / Σ computed lane-steps over
    /// all its queues; `None` when it trained nothing (e.g. a resume that only finalizes).
    pub fn lane_occupancy(&self) -> Option<f64> {
        (self.lane_steps.computed > 0).then(|| self.lane_steps.occupancy())
    }
}

/// Most runs in one queue: a queue's records stream out as its agents finish, so this
/// bounds only how much work one rayon task holds (and so how well threads balance).
pub const MAX_QUEUE: usize = 1024;

/// Fewest runs per queue when a group is split across threads: two agents per lane, so a
/// lane that finishes early has another agent to load.
pub const MIN_SPLIT: usize = 2 * LANES;

/// Group runs by pack key (in order of first appearance, i.e. run_id order) and split each
/// group into queues: `threads` queues where the group has ≥ [`MIN_SPLIT`] runs per queue
/// (so one group can occupy every thread), more when a queue would exceed [`MAX_QUEUE`].
/// Run j of a group goes to queue j mod q, so the queues of a group are alike in cost.
pub fn make_queues(runs: Vec<RunSpec>, threads: usize) -> Vec<Vec<RunSpec>> {
    let mut by_key: BTreeMap<String, Vec<RunSpec>> = BTreeMap::new();
    let mut order: Vec<String> = Vec::new();
    for r in runs {
        let k = r.config.pack_key();
        if !by_key.contains_key(&k) {
            order.push(k.clone());
        }
        by_key.entry(k).or_default().push(r);
    }
    let mut queues = Vec::new();
    for k in order {
        let rs = by_key.remove(&k).expect("key present");
        let n = rs.len();
        let q = threads.min(n / MIN_SPLIT).max(n.div_ceil(MAX_QUEUE)).max(1);
        let mut qs: Vec<Vec<RunSpec>> = (0..q).map(|_| Vec::with_capacity(n / q + 1)).collect();
        for (j, r) in rs.into_iter().enumerate() {
            qs[j % q].push(r);
        }
        queues.extend(qs);
    }
    queues
}

/// Lane slots for a queue of `n` runs: 16, or the narrowest power of two that holds them all.
pub fn queue_width(n: usize) -> usize {
    n.next_power_of_two().clamp(1, LANES)
}

/// Train and test one queue of runs sharing a pack key; `emit` receives the records in
/// chunks as agents finish (every chunk holds ≤ `width` tested agents). Returns the
/// training lane-steps. `stop` ends the queue early: agents in training finish, the rest
/// are not started. The records are independent of the queue's composition and width.
pub fn run_queue(
    specs: &[RunSpec],
    width: usize,
    stop: &AtomicBool,
    emit: &mut dyn FnMut(Vec<RunRecord>),
) -> LaneSteps {
    match width {
        16 => run_queue_l::<16>(specs, stop, emit),
        8 => run_queue_l::<8>(specs, stop, emit),
        4 => run_queue_l::<4>(specs, stop, emit),
        2 => run_queue_l::<2>(specs, stop, emit),
        _ => run_queue_l::<1>(specs, stop, emit),
    }
}

fn run_queue_l<const L: usize>(
    specs: &[RunSpec],
    stop: &AtomicBool,
    emit: &mut dyn FnMut(Vec<RunRecord>),
) -> LaneSteps {
    let cfg = &specs[0].config;
    let mut it = specs.iter().enumerate();
    let mut next = || {
        if stop.load(Ordering::SeqCst) {
            return None;
        }
        it.next().map(|(i, s)| {
            (
                i,
                Agent {
                    seed: s.config.seed,
                    beta: s.config.beta,
                },
            )
        })
    };
    let mut pending: Vec<(usize, TrainOutcome)> = Vec::new();
    let mut since = Instant::now();
    let mut flush = |pending: &mut Vec<(usize, TrainOutcome)>, since: &mut Instant| {
        if pending.is_empty() {
            return;
        }
        let recs = test_outcomes::<L>(specs, std::mem::take(pending), since.elapsed());
        *since = Instant::now();
        emit(recs);
    };
    let mut done = |i: usize, o: TrainOutcome| {
        pending.push((i, o));
        if pending
            .iter()
            .filter(|(_, o)| o.status == Status::Ok)
            .count()
            >= L
        {
            flush(&mut pending, &mut since);
        }
    };
    let steps = train_queue::<L>(cfg, &mut next, &mut done);
    flush(&mut pending, &mut since);
    steps
}

/// Test the trained agents among `outs` (≤ L of them) on L lanes, and make their records.
/// `wall` is the queue's time since its previous chunk, shared out evenly as `wall_s`.
fn test_outcomes<const L: usize>(
    specs: &[RunSpec],
    outs: Vec<(usize, TrainOutcome)>,
    wall: Duration,
) -> Vec<RunRecord> {
    let t0 = Instant::now();
    let cfg = &specs[0].config;
    let ok: Vec<usize> = (0..outs.len())
        .filter(|&j| outs[j].1.status == Status::Ok)
        .collect();
    let mut tests: Vec<Vec<Vec<u32>>> = vec![Vec::new(); outs.len()];
    let mut test_steps = vec![0u64; outs.len()];
    if !ok.is_empty() {
        let params: Vec<Vec<f64>> = ok.iter().map(|&j| outs[j].1.params.clone()).collect();
        let seeds: Vec<u64> = ok.iter().map(|&j| specs[outs[j].0].config.seed).collect();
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
            for (k, &j) in ok.iter().enumerate() {
                test_steps[j] += lens[k].iter().map(|&v| v as u64).sum::<u64>();
                tests[j].push(lens[k].clone());
            }
        }
    }
    let wall = (wall + t0.elapsed()).as_secs_f64() / outs.len() as f64;
    outs.into_iter()
        .zip(tests)
        .zip(test_steps)
        .map(|(((i, o), t), ts)| {
            let s = &specs[i];
            RunRecord {
                run_id: s.run_id,
                axis_values: s.axis_values.clone(),
                config: s.config.clone(),
                status: o.status,
                train_lengths: o.lengths,
                test_lengths: t,
                train_env_steps: o.env_steps,
                test_env_steps: ts,
                wall_s: wall,
            }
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

/// What the writer thread did: runs committed, totals of the records it received, and the
/// records not committed yet (the caller commits them when training is over).
struct Written {
    committed: u64,
    env_steps: u64,
    diverged: u64,
    rest: Vec<RunRecord>,
}

/// The writer thread's loop: receive record chunks until every trainer is done, committing
/// every `commit_runs` runs or `commit_every`. On a commit error it raises `cancel` (the
/// trainers stop loading agents) and returns the error; what was committed stays valid.
fn write_records(
    rx: mpsc::Receiver<Vec<RunRecord>>,
    ds: &Dataset,
    opts: &SweepOptions,
    shard: &str,
    cancel: &AtomicBool,
    rep: &mut Reporter,
) -> Result<Written> {
    let mut w = Written {
        committed: 0,
        env_steps: 0,
        diverged: 0,
        rest: Vec::new(),
    };
    let mut last_commit = Instant::now();
    for recs in rx.iter() {
        let steps: u64 = recs
            .iter()
            .map(|r| r.train_env_steps + r.test_env_steps)
            .sum();
        w.env_steps += steps;
        w.diverged += recs.iter().filter(|r| r.status == Status::Diverged).count() as u64;
        rep.advance(recs.len() as u64, steps);
        w.rest.extend(recs);
        if w.rest.len() >= opts.commit_runs || last_commit.elapsed() >= opts.commit_every {
            // A chunk may hold more runs than a commit: ≤ commit_runs per part.
            for part in w.rest.chunks(opts.commit_runs) {
                match ds.commit(part, shard) {
                    Ok(n) => w.committed += n as u64,
                    Err(e) => {
                        cancel.store(true, Ordering::SeqCst);
                        return Err(e);
                    }
                }
            }
            w.rest.clear();
            last_commit = Instant::now();
        }
    }
    Ok(w)
}

/// Lower the calling thread's CPU priority (Linux: nice +10 for this thread only, as
/// setpriority(PRIO_PROCESS, 0, …) applies to the calling thread there). Elsewhere, and
/// if the call fails, the thread keeps its priority: only speed depends on it.
fn lower_priority() {
    #[cfg(target_os = "linux")]
    {
        unsafe extern "C" {
            fn setpriority(which: i32, who: u32, prio: i32) -> i32;
        }
        // SAFETY: a plain syscall wrapper taking integers; it touches no memory of ours.
        let _ = unsafe { setpriority(0, 0, 10) };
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
    let queues = make_queues(todo, threads);
    summary.lanes = queues
        .iter()
        .map(|q| queue_width(q.len()))
        .max()
        .unwrap_or(0);
    summary.queues = queues.len();
    let pending: u64 = queues.iter().map(|q| q.len() as u64).sum();
    let mut rep = Reporter::new(opts.progress, pending);

    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("rsem-train-{i}"))
        .build()
        .context("cannot start the thread pool")?;
    // Bounded: if the disk (or the writer) is slow, workers wait instead of piling records
    // up in memory. A chunk holds ≤ LANES runs, so this is ≤ 4·commit_runs runs in flight.
    let backlog = (4 * opts.commit_runs / LANES).max(2 * threads);
    let (tx, rx) = mpsc::sync_channel::<Vec<RunRecord>>(backlog);
    let stop = cancel.clone();
    let (written, lane_steps) = std::thread::scope(|s| {
        // The writer: Parquet encoding and commits on their own thread, at a lower CPU
        // priority than the training threads, so that on a machine with `threads` cores it
        // runs in the time the trainers leave (a queue's tail), not in theirs; the backlog
        // bound makes the trainers wait for it if it falls behind.
        let writer = std::thread::Builder::new()
            .name("rsem-writer".into())
            .spawn_scoped(s, || {
                lower_priority();
                write_records(rx, &ds, opts, &shard_label, &cancel, &mut rep)
            })
            .expect("cannot start the writer thread");
        let alive = AtomicU64::new(0);
        let computed = AtomicU64::new(0);
        pool.install(|| {
            queues.into_par_iter().for_each_with(tx, |tx, queue| {
                if stop.load(Ordering::SeqCst) {
                    return;
                }
                // The writer only hangs up on a write error; then there is nothing to do.
                let s = run_queue(&queue, queue_width(queue.len()), &stop, &mut |recs| {
                    let _ = tx.send(recs);
                });
                alive.fetch_add(s.alive, Ordering::Relaxed);
                computed.fetch_add(s.computed, Ordering::Relaxed);
            })
        });
        let steps = LaneSteps {
            alive: alive.into_inner(),
            computed: computed.into_inner(),
        };
        (writer.join().expect("writer thread panicked"), steps)
    });
    rep.finish();
    let w = written?;
    summary.lane_steps = lane_steps;
    summary.env_steps = w.env_steps;
    summary.diverged = w.diverged;
    // The last part and runs.parquet are written here, at normal priority: nothing trains now.
    summary.committed = w.committed + ds.commit(&w.rest, &shard_label)? as u64;
    summary.interrupted = cancel.load(Ordering::SeqCst);
    summary.complete = ds.finalize(summary.lane_occupancy())?;
    summary.wall_s = t0.elapsed().as_secs_f64();
    Ok(summary)
}
