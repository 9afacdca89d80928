//! The Monte-Carlo EM trainer: risk-sensitive REINFORCE (the paper's Theorem 1).
//!
//! One iteration k of one agent:
//! 1. **E-step** — sample N episodes with θ^k and weight every step (eq. 8, or eq. 9 with
//!    `weighting: trajectory`): w_t = e^{βR_t} for β ≠ 0, and w_t = R_t for β = 0
//!    (REINFORCE), where R_t is the discounted reward-to-go; optionally rescaled by a
//!    constant power of two per run (`normalize`, [`step_weights`]).
//! 2. **Baseline** — w − mean(w) or standardised over all N·T steps of the iteration; or,
//!    with `baseline: critic`, w_t = y_t − V_{φ^k}(s_t), where y_t are the step-1 weights
//!    and φ^k the lane's critic fitted on earlier iterations only ([`crate::critic`]).
//!    Then (subtract-then-fit) the **critic fit**: `critic_steps` optimiser steps of the
//!    critic on ½·mean_t (V_φ(s_t) − y_t)² over the iteration's sample (φ^k → φ^{k+1}),
//!    at `critic_lr` under the same schedule and [`crate::optim::ScheduleUnit`] as the
//!    policy (with `step`, counting the critic's own optimiser steps). A non-finite loss
//!    or parameter marks the run diverged.
//! 3. **M-step** — K gradient steps on L(θ) = Σ_{i,t} w_{i,t} log π_θ(a_{i,t}|s_{i,t})
//!    over that *fixed* sample, each recomputing log π under the current θ. β > 0 ascends
//!    L (maximise log p(O), eq. 6); β < 0 descends it (minimise log p(O′), eq. 7); so the
//!    step direction is sign(β)·∇L, and +∇L for β = 0. The step size α_k and Adam's bias
//!    correction follow [`crate::optim::ScheduleUnit`] (per EM iteration by default).
//!
//! N = 1, K = 1 with SGD is exactly update (8) in its summed form
//! θ ← θ + α·sign(β)·Σ_t e^{βR_t}∇log π(a_t|s_t) (`tests/em.rs` checks it to the bit).
//! With `weighting: trajectory` the K-step M-step maximises the Monte-Carlo EM bound of
//! that sample; the reward-to-go form (eq. 8) with K > 1 is not that bound's M-step.
//!
//! Layout: one trainer ([`train_queue`]) for every N and K. L lane slots each run one
//! agent, with its own weights (and critic), its own β and seed, its own optimisers and random streams
//! ([`crate::rng`]), on its own clock: the environment and the policy's forward pass run
//! for all L lanes at once (lane-minor SIMD, [`crate::policy`]); when a lane's N-th
//! episode of an iteration ends, that lane alone does steps 1–3 above (the M-step
//! vectorised along the hidden units, `lane_m_step`) and starts its next episode, and a
//! lane whose agent is done takes the next agent of the queue. Lanes never read each
//! other's data, so an agent's outcome equals that agent trained alone (`tests/lanes.rs`).
//! The same trainer on a [`LaneSource`] ([`train_lanes`]) can also hand its agents over
//! between two episodes ([`Migrant`]) and resume agents handed over by other packs: the
//! sweep uses it to pack a group's last agents together ([`crate::sweep`]).

use crate::config::{Baseline, Reduce, RunConfig, Status, Weighting};
use crate::critic::{self, CriticLayout};
use crate::env::{ended_lanes, reward_to_go_rewards_into, train_env_index, CartPole, Env, EnvKind};
use crate::optim::{step_size, AdamParams, BiasCorrections, Optimizer, ScheduleUnit};
use crate::policy::{self, Layout};
use crate::real::Real;
use crate::risky_chain::RiskyChain;
use crate::rng::{stream, LaneStreams, Purpose};
use crate::simd::{isa_dispatch, Isa};

/// Agents per SIMD pack (f32 lanes: one AVX-512 register, two AVX2 registers).
pub const LANES: usize = 16;

/// Discounted reward-to-go R_t = Σ_{t'≥t} γ^{t'−t} r_{t'} of an episode of `len` steps
/// with reward 1 on every step (cart-pole's reward).
pub fn reward_to_go(len: usize, gamma: f64) -> Vec<f64> {
    let mut r = vec![0.0; len];
    let mut acc = 0.0;
    for t in (0..len).rev() {
        acc = 1.0 + gamma * acc;
        r[t] = acc;
    }
    r
}

/// The largest discounted return an episode can have: R_max = Σ_{t<max_steps} γ^t (reward 1
/// per step), accumulated exactly as [`reward_to_go`] accumulates R_0 of a full episode.
pub fn max_return(max_steps: u32, gamma: f64) -> f64 {
    let mut acc = 0.0;
    for _ in 0..max_steps {
        acc = 1.0 + gamma * acc;
    }
    acc
}

/// The exponent j of `normalize`'s constant rescale 2^{−j} for a run: j = round(β·R_max/ln 2)
/// for β > 0 (so e^{βR}·2^{−j} ≤ e^{β(R − R_max)}·√2 ≤ √2 for every R ≤ R_max), 0 for β ≤ 0
/// (e^{βR} ≤ 1 already). A power of two, so the rescale is exact in binary: see
/// [`step_weights`].
pub fn normalize_exponent(beta: f64, max_steps: u32, gamma: f64) -> i32 {
    if beta > 0.0 {
        (beta * max_return(max_steps, gamma) / std::f64::consts::LN_2).round() as i32
    } else {
        0
    }
}

/// Weights of one agent's E-step batch: `rtg[i][t]` is episode i's reward-to-go.
///
/// - β ≠ 0: w = e^{βR}·2^{−j}, where `norm_exp` j is fixed per run: 0 for raw weights, and
///   [`normalize_exponent`] with `normalize` (issue 9 item 3): shifting every log-weight by
///   the *same* constant j·ln 2 ≈ β·R_max makes `normalize` exactly a constant factor for
///   the whole run. Computed as e^{βR} × 2^{−j} (the raw f64 weight times an exact power of
///   two: the same bits scaled, barring subnormals) while e^{βR} is a finite f64, i.e.
///   βR ≤ 709.78; beyond that as e^{βR − j·ln 2}, which stays ≤ √2.
/// - β = 0: w = R (normalisation does not apply);
/// - R is R_t (`RewardToGo`) or the whole return R_0 on every step (`Trajectory`);
/// - then the baseline: w − mean(w), or (w − mean(w))/(std(w) + ε) with the unbiased std
///   and ε = f32::EPSILON as in PyTorch's REINFORCE example. With `Baseline::Critic` the
///   weights are returned as they are (as with `None`): they are the critic's targets y_t,
///   and the trainer subtracts V_φ(s_t) ([`train_queue`], [`crate::critic`]).
///
/// Finite range of raw weights (γ = 0.99, 200 steps: R ≤ R_max = 86.60): the trainer casts
/// w to f32, so e^{βR} must stay below 3.4·10³⁸: β ≤ 88.72/86.60 = 1.024 (f32), and
/// β ≤ 709.78/86.60 = 8.196 in f64. For β < 0 raw weights never overflow but underflow to
/// 0 (no gradient) where βR < −103.3 (f32, subnormal) — every step of a full episode's first
/// part for β < −1.19 — and βR < −745.1 in f64. With `normalize`, β > 0 weights lie in
/// [e^{−βR_max}·2^{−1/2}, √2]: finite for every β, underflowing only for steps with small R.
pub fn step_weights(
    rtg: &[Vec<f64>],
    beta: f64,
    weighting: Weighting,
    norm_exp: i32,
    baseline: Baseline,
) -> Vec<Vec<f64>> {
    let flat: Vec<f64> = rtg.iter().flatten().copied().collect();
    let lens: Vec<u32> = rtg.iter().map(|e| e.len() as u32).collect();
    let mut w = Vec::with_capacity(flat.len());
    step_weights_into(&flat, &lens, beta, weighting, norm_exp, baseline, &mut w);
    let mut at = 0;
    rtg.iter()
        .map(|ep| {
            let e = w[at..at + ep.len()].to_vec();
            at += ep.len();
            e
        })
        .collect()
}

/// [`step_weights`] on the episodes laid out back to back: `rtg` holds episode i's
/// reward-to-go at its place after the `lens[..i]` steps before it; the weights go to `w`
/// (cleared first) in the same layout. The trainer's form: no allocation per episode.
pub fn step_weights_into(
    rtg: &[f64],
    lens: &[u32],
    beta: f64,
    weighting: Weighting,
    norm_exp: i32,
    baseline: Baseline,
    w: &mut Vec<f64>,
) {
    w.clear();
    let raw = RawWeight::new(beta, norm_exp);
    let mut at = 0;
    for &n in lens {
        let ep = &rtg[at..at + n as usize];
        at += n as usize;
        for t in 0..ep.len() {
            let r = match weighting {
                Weighting::RewardToGo => ep[t],
                Weighting::Trajectory => ep[0],
            };
            w.push(raw.of(r));
        }
    }
    apply_baseline(w, baseline);
}

/// One run's E-step weight of a return R before any baseline: e^{βR}·2^{−j} for β ≠ 0 (j =
/// `norm_exp`, see [`step_weights`]), R itself for β = 0. A pure function of (β, j, R), so
/// a table of it by R's value holds the same bits ([`UnitRewardWeights`]).
#[derive(Clone, Copy, Debug)]
pub struct RawWeight {
    beta: f64,
    norm_exp: i32,
    shift: f64,
    n_big: u32,
    big: f64,
    last: f64,
}

impl RawWeight {
    pub fn new(beta: f64, norm_exp: i32) -> Self {
        // × 2^{−j} as (2^{−1000})^n · 2^{−j'} with j = 1000·n + j', 0 < j' ≤ 1000 where
        // j > 1000: factors that are normal f64s, so the product is exact unless subnormal.
        let (mut j, mut n_big) = (norm_exp, 0u32);
        while j > 1000 {
            n_big += 1;
            j -= 1000;
        }
        RawWeight {
            beta,
            norm_exp,
            shift: norm_exp as f64 * std::f64::consts::LN_2,
            n_big,
            big: 2f64.powi(-1000),
            last: 2f64.powi(-j),
        }
    }

    /// The weight of return `r`.
    #[inline]
    pub fn of(&self, r: f64) -> f64 {
        if self.beta == 0.0 {
            return r;
        }
        let x = self.beta * r;
        let e = x.exp();
        if self.norm_exp == 0 {
            e
        } else if e.is_finite() {
            let mut v = e;
            for _ in 0..self.n_big {
                v *= self.big;
            }
            v * self.last
        } else {
            (x - self.shift).exp()
        }
    }
}

/// The baseline step of [`step_weights`] on one iteration's weights, in place: nothing for
/// `None` and `Critic` (the trainer subtracts V_φ(s_t) itself: it needs the states), the
/// batch mean, or the standardisation.
pub fn apply_baseline(w: &mut [f64], baseline: Baseline) {
    let batch = match baseline {
        Baseline::None | Baseline::Critic => false,
        Baseline::BatchMean | Baseline::Standardize => true,
    };
    let n = w.len();
    if batch && n > 0 {
        let mean = w.iter().sum::<f64>() / n as f64;
        let scale = if baseline == Baseline::Standardize {
            let ss: f64 = w.iter().map(|v| (v - mean) * (v - mean)).sum();
            let std = if n > 1 {
                (ss / (n - 1) as f64).sqrt()
            } else {
                0.0
            };
            1.0 / (std + f32::EPSILON as f64)
        } else {
            1.0
        };
        for v in w.iter_mut() {
            *v = (*v - mean) * scale;
        }
    }
}

/// E-step weights of an environment whose every step earns exactly +1 (cart-pole,
/// [`Env::UNIT_REWARD`]): then R_t depends only on the steps left, k = len − t, and so does
/// its raw weight. Kept per agent by k (filled as longer episodes arrive), so an episode's
/// weights are table reads instead of a dependent reward-to-go recursion and an `exp` per
/// step; the entries are [`reward_to_go`]'s R and [`RawWeight::of`] of it, so the bits are
/// those of [`step_weights_into`] (`tests/em.rs`).
#[derive(Clone, Debug)]
pub struct UnitRewardWeights {
    gamma: f64,
    raw: RawWeight,
    /// `rtg[k]`: R with k steps left (`rtg[0]` = 0).
    rtg: Vec<f64>,
    /// `w[k]`: the raw weight of `rtg[k]`.
    w: Vec<f64>,
}

impl UnitRewardWeights {
    pub fn new(beta: f64, norm_exp: i32, gamma: f64) -> Self {
        UnitRewardWeights {
            gamma,
            raw: RawWeight::new(beta, norm_exp),
            rtg: vec![0.0],
            w: vec![0.0],
        }
    }

    fn grow(&mut self, k: usize) {
        while self.rtg.len() <= k {
            // The recursion of `reward_to_go`: acc = 1 + γ·acc, one step further back.
            let r = 1.0 + self.gamma * self.rtg[self.rtg.len() - 1];
            self.rtg.push(r);
            self.w.push(self.raw.of(r));
        }
    }

    /// [`step_weights_into`] for episodes of +1 rewards of lengths `lens` (back to back).
    pub fn weights_into(
        &mut self,
        lens: &[u32],
        weighting: Weighting,
        baseline: Baseline,
        w: &mut Vec<f64>,
    ) {
        w.clear();
        for &n in lens {
            let n = n as usize;
            self.grow(n);
            match weighting {
                Weighting::RewardToGo => w.extend(self.w[1..=n].iter().rev()),
                Weighting::Trajectory => w.extend(std::iter::repeat_n(self.w[n], n)),
            }
        }
        apply_baseline(w, baseline);
    }
}

/// log(mean(e^x)) without overflow.
pub fn log_mean_exp(xs: &[f64]) -> f64 {
    let m = xs.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    if !m.is_finite() {
        return m;
    }
    let s: f64 = xs.iter().map(|x| (x - m).exp()).sum();
    m + (s / xs.len() as f64).ln()
}

/// The run's `normalize` exponent (0 without `normalize`): see [`step_weights`].
pub fn norm_exp(cfg: &RunConfig, beta: f64) -> i32 {
    if cfg.normalize {
        normalize_exponent(beta, cfg.max_steps, cfg.gamma)
    } else {
        0
    }
}

/// Step size and Adam bias-correction index of a gradient step: `k` is the EM iteration,
/// `taken` the optimiser's steps so far ([`crate::optim::ScheduleUnit`]).
#[inline(always)]
pub fn schedule_at(cfg: &RunConfig, k: usize, taken: u64) -> (f64, u64) {
    schedule_at_lr(cfg, cfg.lr, k, taken)
}

/// [`schedule_at`] for base step size `lr` (the critic's, [`RunConfig::effective_critic_lr`]):
/// the same schedule, decay and [`ScheduleUnit`] as the policy's, counting the critic
/// optimiser's own steps under `ScheduleUnit::Step`.
#[inline(always)]
pub fn schedule_at_lr(cfg: &RunConfig, lr: f64, k: usize, taken: u64) -> (f64, u64) {
    let i = match cfg.schedule_unit {
        ScheduleUnit::Iteration => k as u64,
        ScheduleUnit::Step => taken,
    };
    (step_size(lr, cfg.schedule, cfg.lr_decay, i), i + 1)
}

/// The critic's part of iteration k of one lane ([`crate::critic`]): `critic_steps`
/// optimiser steps descending ½·mean_t (V_φ(s_t) − y_t)² on the iteration's sample, each at
/// the critic's scheduled step size ([`schedule_at_lr`]). Returns whether the loss or a
/// parameter became non-finite (the run diverged). `values` are V_φ(s_t) of `p` on `obs`,
/// as the baseline computed them, and serve the first step ([`critic::loss_grad_given`]).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn critic_m_step<T: Real>(
    clay: CriticLayout,
    cfg: &RunConfig,
    p: &mut [[T; 1]],
    opt: &mut Optimizer<T, 1>,
    obs: &[[T; 4]],
    targets: &[T],
    values: &[T],
    grad: &mut [[T; 1]],
    k: usize,
    bcs: &mut BiasCorrections,
) -> bool {
    let lr = cfg.effective_critic_lr();
    for s in 0..cfg.critic_steps {
        // The first step's V_φ(s_t) are the baseline's values (same φ, same sample).
        let loss = if s == 0 {
            critic::loss_grad_given(clay, p, obs, targets, values, grad)
        } else {
            critic::loss_grad(clay, p, obs, targets, grad)
        };
        if !loss.is_finite() {
            return true;
        }
        // Descent as ascent along −∇ℓ (exact: see [`critic::fit`]).
        for g in grad.iter_mut() {
            g[0] = -g[0];
        }
        let (a, t) = schedule_at_lr(cfg, lr, k, opt.steps_taken());
        opt.ascend_corrected(p, grad, a, bcs.at(t));
        if !all_finite(p) {
            return true;
        }
    }
    false
}

/// Whether every value is finite, without a branch per value: an `any` that stops at the
/// first non-finite value compiles to a scalar compare-and-branch loop, which cost ~5% of
/// training time checking θ and ∇ after every M-step; this fold vectorises.
#[inline(always)]
fn all_finite<T: Real>(xs: &[[T; 1]]) -> bool {
    xs.iter().fold(true, |ok, x| ok & x[0].is_finite())
}

/// The M-step direction's sign: sign(β), and +1 for REINFORCE (β = 0).
pub fn direction_sign(beta: f64) -> f64 {
    if beta < 0.0 {
        -1.0
    } else {
        1.0
    }
}

/// One agent of a pack: its seed and β (everything else is shared by the pack).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Agent {
    pub seed: u64,
    pub beta: f64,
}

/// What training produced for one agent.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainOutcome {
    /// Length (steps) of every training episode, in order. Stops at the episode whose
    /// update diverged.
    pub lengths: Vec<u32>,
    /// Undiscounted return (sum of rewards, in step order) of the same episodes; on
    /// cart-pole it equals the length.
    pub returns: Vec<f64>,
    pub status: Status,
    /// Final parameters (single-agent flat layout, see [`crate::policy`]).
    pub params: Vec<f64>,
    /// Real (alive) environment transitions during training.
    pub env_steps: u64,
}

/// Initial parameters of the agent with this seed (independent of β).
pub fn initial_params(cfg: &RunConfig, seed: u64) -> Vec<f64> {
    policy::init_params(
        cfg.hidden as usize,
        &mut stream(seed, Purpose::PolicyInit, 0),
    )
}

/// The action of every lane: greedy (d > 0, i.e. π(1|s) > ½), or sampled with one uniform
/// per lane from the lane's stream (every lane draws, so a lane's k-th step always uses its
/// stream's k-th number after the reset draws).
#[inline(always)]
#[allow(clippy::needless_range_loop)]
pub(crate) fn choose_actions<T: Real, const L: usize>(
    d: &[T; L],
    rngs: &mut LaneStreams<L>,
    greedy: bool,
) -> [bool; L] {
    // Lane loops written out (not `array::from_fn`, which may be outlined and then compiled
    // at baseline, outside the ISA wrapper).
    let mut right = [false; L];
    if greedy {
        for l in 0..L {
            right[l] = d[l] > T::ZERO;
        }
    } else {
        let p = policy::prob_right(d);
        let bits = rngs.next_u64();
        let mut u = [T::ZERO; L];
        for l in 0..L {
            u[l] = T::unit_from_bits(bits[l]);
        }
        for l in 0..L {
            right[l] = u[l] < p[l];
        }
    }
    right
}

/// Training lane-steps of a pack: `computed` counts every lane of every environment step
/// the pack took (L per step), `alive` those that advanced a training episode. Their ratio
/// is the pack's lane occupancy; idle lanes (no agent left in the queue) and lanes waiting
/// for nothing count as computed but not alive. M-step work is not counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LaneSteps {
    pub alive: u64,
    pub computed: u64,
}

impl LaneSteps {
    pub fn add(&mut self, o: LaneSteps) {
        self.alive += o.alive;
        self.computed += o.computed;
    }

    /// alive / computed (1 when nothing was computed).
    pub fn occupancy(&self) -> f64 {
        if self.computed == 0 {
            1.0
        } else {
            self.alive as f64 / self.computed as f64
        }
    }
}

/// Train agents that share `cfg` except for seed and β on L lanes: the agents form a
/// queue, lane slots take the next one as soon as theirs is done ([`train_queue`]).
/// Returns the outcomes in the order of `agents`; each is that of the agent trained alone.
/// Runs on the best instruction set of this CPU ([`Isa::selected`]); the result is the same
/// on every one ([`train_pack_on`]).
pub fn train_pack<const L: usize>(cfg: &RunConfig, agents: &[Agent]) -> Vec<TrainOutcome> {
    train_pack_on::<L>(Isa::selected(), cfg, agents)
}

/// [`train_pack`] compiled for a given instruction set (bit-identical results on all).
pub fn train_pack_on<const L: usize>(
    isa: Isa,
    cfg: &RunConfig,
    agents: &[Agent],
) -> Vec<TrainOutcome> {
    let mut it = agents.iter().copied().enumerate();
    let mut outs: Vec<Option<TrainOutcome>> = vec![None; agents.len()];
    train_queue_on::<L>(isa, cfg, &mut || it.next(), &mut |i, o| outs[i] = Some(o));
    outs.into_iter()
        .map(|o| o.expect("every queued agent finishes"))
        .collect()
}

/// Train every agent `next` yields (an id and the agent) on L lane slots; `done(id, outcome)`
/// is called as each finishes (in order of finishing, which depends on the other agents;
/// the outcome does not). Returns the training lane-step counts. Best instruction set of
/// this CPU, same bits on every one ([`train_queue_on`]).
pub fn train_queue<const L: usize>(
    cfg: &RunConfig,
    next: &mut dyn FnMut() -> Option<(usize, Agent)>,
    done: &mut dyn FnMut(usize, TrainOutcome),
) -> LaneSteps {
    train_queue_on::<L>(Isa::selected(), cfg, next, done)
}

isa_dispatch! {
    /// [`train_queue`] compiled for a given instruction set (bit-identical results on all).
    pub fn train_queue_on<const L: usize>(
        cfg: &RunConfig,
        next: &mut dyn FnMut() -> Option<(usize, Agent)>,
        done: &mut dyn FnMut(usize, TrainOutcome)
    ) -> LaneSteps => train_queue_body
}

/// What a lane slot loads: a fresh agent (its id and itself), or an agent that trained in
/// another pack and was handed over there at an episode boundary ([`Migrant`]).
pub enum Job {
    Fresh(usize, Agent),
    Resume(Box<Migrant>),
}

/// An agent between two of its training episodes, with everything its next episodes depend
/// on: its parameters, optimisers and critic, its episode counter and record, and its
/// iteration buffer (the steps of the current iteration's episodes so far, N > 1). Its next
/// episode draws from (seed, train, episode) whatever lane resumes it, so an agent handed
/// over any number of times ends with the outcome it has trained alone (`tests/lanes.rs`).
pub struct Migrant {
    la: LaneAgent,
    obs: Vec<[f32; 4]>,
    right: Vec<bool>,
    d: Vec<f32>,
    rew: Vec<f64>,
}

impl Migrant {
    /// The id the agent was queued with.
    pub fn id(&self) -> usize {
        self.la.id
    }

    /// Training episodes it has finished.
    pub fn episode(&self) -> usize {
        self.la.episode
    }
}

/// Where a pack's lanes get their agents ([`train_lanes`]), and where they go.
pub trait LaneSource {
    /// The next job for an empty lane slot, or `None` (the slot stays idle).
    fn next(&mut self) -> Option<Job>;
    /// Polled every step while some lane is idle: may [`Self::next`] have a job now?
    fn ready(&mut self) -> bool {
        false
    }
    /// Asked after every step while `live` (> 0) of the `lanes` (> 1) slots hold an agent
    /// and no hand-over is under way: how many agents to hand over (0: none; ≥ live: all).
    /// If some, the first that many lanes to end an episode leave, each to
    /// [`Self::handed`] (or to [`Self::done`] if that episode was its last), then
    /// [`Self::handover_ended`] is called; from the first hand-over on, the pack loads no
    /// agent again.
    fn hand_over(&mut self, _live: usize, _lanes: usize) -> usize {
        0
    }
    fn handed(&mut self, _m: Migrant) {
        unreachable!("hand_over said no")
    }
    /// The agents [`Self::hand_over`] asked for have all left.
    fn handover_ended(&mut self) {}
    /// An agent finished training (or diverged).
    fn done(&mut self, id: usize, outcome: TrainOutcome);
}

/// Train the jobs of `src` on L lane slots ([`LaneSource`]): the same per-lane-clock trainer
/// as [`train_queue`], whose agents can also move between packs. Best instruction set of
/// this CPU, same bits on every one.
pub fn train_lanes<const L: usize>(cfg: &RunConfig, src: &mut dyn LaneSource) -> LaneSteps {
    train_lanes_on::<L>(Isa::selected(), cfg, src)
}

isa_dispatch! {
    /// [`train_lanes`] compiled for a given instruction set (bit-identical results on all).
    pub fn train_lanes_on<const L: usize>(
        cfg: &RunConfig,
        src: &mut dyn LaneSource
    ) -> LaneSteps => train_lanes_body
}

/// [`train_queue`]'s queue as a [`LaneSource`].
struct QueueSource<'a> {
    next: &'a mut dyn FnMut() -> Option<(usize, Agent)>,
    done: &'a mut dyn FnMut(usize, TrainOutcome),
}

impl LaneSource for QueueSource<'_> {
    fn next(&mut self) -> Option<Job> {
        (self.next)().map(|(id, a)| Job::Fresh(id, a))
    }

    fn done(&mut self, id: usize, outcome: TrainOutcome) {
        (self.done)(id, outcome)
    }
}

/// Scratch of one lane's M-step in the single-agent, unit-major layout: parameters and
/// gradient split into per-unit columns (j = 0..H contiguous), so that one step of one
/// agent's backward pass is one fused loop over the hidden units, vectorised along j.
struct LaneScratch<T> {
    w1: [Vec<T>; 4],
    b1: Vec<T>,
    w20: Vec<T>,
    w21: Vec<T>,
    /// w21 − w20 (the same value the lane-minor kernel computes at every step).
    dw: Vec<T>,
    pre: Vec<T>,
    gw: [Vec<T>; 4],
    gb1: Vec<T>,
    g20: Vec<T>,
    g21: Vec<T>,
    grad: Vec<[T; 1]>,
    /// c_t per step (fixed-width kernel).
    c: Vec<T>,
}

impl<T: Real> LaneScratch<T> {
    fn new(lay: Layout) -> Self {
        let h = lay.hidden;
        let z = || vec![T::ZERO; h];
        LaneScratch {
            w1: [z(), z(), z(), z()],
            b1: z(),
            w20: z(),
            w21: z(),
            dw: z(),
            pre: z(),
            gw: [z(), z(), z(), z()],
            gb1: z(),
            g20: z(),
            g21: z(),
            grad: vec![[T::ZERO; 1]; lay.n_params()],
            c: Vec::new(),
        }
    }
}

/// One agent's M-step (K gradient steps and optimiser steps) on its own episode: `obs`,
/// `right`, `d0` (the rollout's logit differences, i.e. the forward pass under the current
/// θ) and the E-step weights `w`, one per step. Returns whether the agent diverged.
///
/// Per parameter the operations and their order are exactly those of
/// [`policy::forward`] / [`policy::accumulate_grad`] on that agent's lane (grad += term in
/// step order, the same term expressions), only vectorised along the hidden units instead
/// of along agents; so the result has the same bits as a lane-minor M-step over the pack
/// (the lockstep trainer this replaced, `tests/lanes.rs`). The sample is the iteration's N
/// episodes back to back (episode n outer, step t inner: the accumulation order of the
/// gradient). `k` is the EM iteration (the schedule, [`schedule_at`]).
#[inline(always)]
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
fn lane_m_step<T: Real>(
    lay: Layout,
    cfg: &RunConfig,
    sign: T,
    p: &mut [[T; 1]],
    opt: &mut Optimizer<T, 1>,
    obs: &[[T; 4]],
    right: &[bool],
    d0: &[T],
    w: &[T],
    s: &mut LaneScratch<T>,
    k: usize,
    bcs: &mut BiasCorrections,
) -> bool {
    for m in 0..cfg.m_steps {
        if lay.hidden == 16 {
            // `first` as a constant: the K = 1 loop is compiled without the recompute path.
            if m == 0 {
                lane_grad_fixed::<T, 16, true>(lay, p, obs, right, d0, w, &mut s.c, &mut s.grad);
            } else {
                lane_grad_fixed::<T, 16, false>(lay, p, obs, right, d0, w, &mut s.c, &mut s.grad);
            }
        } else {
            lane_grad(lay, m == 0, p, obs, right, d0, w, s);
        }
        let grad = &mut s.grad;
        for g in grad.iter_mut() {
            g[0] *= sign;
        }
        let (lr, t) = schedule_at(cfg, k, opt.steps_taken());
        opt.ascend_corrected(p, grad, lr, bcs.at(t));
        if !(all_finite(grad) && all_finite(p)) {
            return true;
        }
    }
    false
}

/// One agent's gradient Σ_t w_t ∇log π(a_t|s_t) (unsigned) into `s.grad`, any H: see
/// [`lane_m_step`]. `first`: θ is the rollout's θ, so `d0` is the forward pass's d.
#[inline(always)]
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
fn lane_grad<T: Real>(
    lay: Layout,
    first: bool,
    p: &[[T; 1]],
    obs: &[[T; 4]],
    right: &[bool],
    d0: &[T],
    w: &[T],
    s: &mut LaneScratch<T>,
) {
    let h = lay.hidden;
    {
        for j in 0..h {
            for i in 0..4 {
                s.w1[i][j] = p[lay.w1(j, i)][0];
            }
            s.b1[j] = p[lay.b1(j)][0];
            s.w20[j] = p[lay.w2(0, j)][0];
            s.w21[j] = p[lay.w2(1, j)][0];
            s.dw[j] = s.w21[j] - s.w20[j];
            for i in 0..4 {
                s.gw[i][j] = T::ZERO;
            }
            s.gb1[j] = T::ZERO;
            s.g20[j] = T::ZERO;
            s.g21[j] = T::ZERO;
        }
        let (b20, b21) = (p[lay.b2(0)][0], p[lay.b2(1)][0]);
        let (mut gb20, mut gb21) = (T::ZERO, T::ZERO);
        let LaneScratch {
            w1,
            b1,
            w20,
            w21,
            dw,
            pre,
            gw,
            gb1,
            g20,
            g21,
            ..
        } = &mut *s;
        let (w10, w11, w12, w13) = (&w1[0][..h], &w1[1][..h], &w1[2][..h], &w1[3][..h]);
        let (b1, w20, w21, dw, pre) = (&b1[..h], &w20[..h], &w21[..h], &dw[..h], &mut pre[..h]);
        let [gw0, gw1, gw2, gw3] = gw;
        let (gw0, gw1, gw2, gw3) = (&mut gw0[..h], &mut gw1[..h], &mut gw2[..h], &mut gw3[..h]);
        let (gb1, g20, g21) = (&mut gb1[..h], &mut g20[..h], &mut g21[..h]);
        for t in 0..obs.len() {
            let o = obs[t];
            for j in 0..h {
                let mut a = b1[j];
                a += w10[j] * o[0];
                a += w11[j] * o[1];
                a += w12[j] * o[2];
                a += w13[j] * o[3];
                pre[j] = a;
            }
            // First gradient step: θ is the rollout's θ, so d is the recorded one.
            let d = if first {
                d0[t]
            } else {
                let (mut z0, mut z1) = (b20, b21);
                for j in 0..h {
                    let hj = pre[j].max(T::ZERO);
                    z0 += w20[j] * hj;
                    z1 += w21[j] * hj;
                }
                z1 - z0
            };
            let g = if right[t] {
                (-d).sigmoid()
            } else {
                -d.sigmoid()
            };
            let c = w[t] * g;
            gb21 += c;
            gb20 -= c;
            for j in 0..h {
                let pj = pre[j];
                let on = pj > T::ZERO;
                let hj = if on { pj } else { T::ZERO };
                g21[j] += c * hj;
                g20[j] -= c * hj;
                let g = c * dw[j];
                let dh = if on { g } else { T::ZERO };
                gb1[j] += dh;
                gw0[j] += dh * o[0];
                gw1[j] += dh * o[1];
                gw2[j] += dh * o[2];
                gw3[j] += dh * o[3];
            }
        }
        let grad = &mut s.grad;
        for j in 0..h {
            for i in 0..4 {
                grad[lay.w1(j, i)][0] = s.gw[i][j];
            }
            grad[lay.b1(j)][0] = s.gb1[j];
            grad[lay.w2(0, j)][0] = s.g20[j];
            grad[lay.w2(1, j)][0] = s.g21[j];
        }
        grad[lay.b2(0)][0] = gb20;
        grad[lay.b2(1)][0] = gb21;
    }
}

/// [`lane_grad`] for a hidden width known at compile time: parameters and gradient
/// accumulators live in registers for the whole episode, and for the first step the
/// c_t = w_t·∂log π/∂d are computed for all steps up front (vectorised along t).
/// Same operations per parameter and step as [`lane_grad`], except that the output
/// layer's a = 0 gradients are not accumulated but taken as 0 − (the a = 1 ones): they are
/// Σ −c·h and Σ −c against Σ c·h and Σ c, accumulated from +0 in the same order, and under
/// round-to-nearest fl(−x − y) = −fl(x + y), while neither sum can reach −0; so 0 − x is
/// that accumulator bit for bit (+0 where x is +0). `FIRST`: θ is the rollout's θ.
#[inline(always)]
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
fn lane_grad_fixed<T: Real, const H: usize, const FIRST: bool>(
    lay: Layout,
    p: &[[T; 1]],
    obs: &[[T; 4]],
    right: &[bool],
    d0: &[T],
    w: &[T],
    c: &mut [T],
    grad: &mut [[T; 1]],
) {
    debug_assert_eq!(lay.hidden, H);
    let n = obs.len();
    let (right, w, c) = (&right[..n], &w[..n], &mut c[..n]);
    let mut w1 = [[T::ZERO; H]; 4];
    let (mut b1, mut w20, mut w21, mut dw) =
        ([T::ZERO; H], [T::ZERO; H], [T::ZERO; H], [T::ZERO; H]);
    for j in 0..H {
        for i in 0..4 {
            w1[i][j] = p[lay.w1(j, i)][0];
        }
        b1[j] = p[lay.b1(j)][0];
        w20[j] = p[lay.w2(0, j)][0];
        w21[j] = p[lay.w2(1, j)][0];
        dw[j] = w21[j] - w20[j];
    }
    let (b20, b21) = (p[lay.b2(0)][0], p[lay.b2(1)][0]);
    if FIRST {
        let d0 = &d0[..n];
        for t in 0..n {
            let d = d0[t];
            let g = if right[t] {
                (-d).sigmoid()
            } else {
                -d.sigmoid()
            };
            c[t] = w[t] * g;
        }
    }
    let mut gw = [[T::ZERO; H]; 4];
    let (mut gb1, mut g21) = ([T::ZERO; H], [T::ZERO; H]);
    let mut gb21 = T::ZERO;
    for t in 0..n {
        let o = obs[t];
        let mut pre = [T::ZERO; H];
        for j in 0..H {
            let mut a = b1[j];
            a += w1[0][j] * o[0];
            a += w1[1][j] * o[1];
            a += w1[2][j] * o[2];
            a += w1[3][j] * o[3];
            pre[j] = a;
        }
        let ct = if FIRST {
            c[t]
        } else {
            let (mut z0, mut z1) = (b20, b21);
            for j in 0..H {
                let hj = pre[j].max(T::ZERO);
                z0 += w20[j] * hj;
                z1 += w21[j] * hj;
            }
            let d = z1 - z0;
            let g = if right[t] {
                (-d).sigmoid()
            } else {
                -d.sigmoid()
            };
            w[t] * g
        };
        gb21 += ct;
        for j in 0..H {
            let pj = pre[j];
            let on = pj > T::ZERO;
            let hj = if on { pj } else { T::ZERO };
            g21[j] += ct * hj;
            let g = ct * dw[j];
            let dh = if on { g } else { T::ZERO };
            gb1[j] += dh;
            gw[0][j] += dh * o[0];
            gw[1][j] += dh * o[1];
            gw[2][j] += dh * o[2];
            gw[3][j] += dh * o[3];
        }
    }
    for j in 0..H {
        for i in 0..4 {
            grad[lay.w1(j, i)][0] = gw[i][j];
        }
        grad[lay.b1(j)][0] = gb1[j];
        grad[lay.w2(0, j)][0] = T::ZERO - g21[j];
        grad[lay.w2(1, j)][0] = g21[j];
    }
    grad[lay.b2(0)][0] = T::ZERO - gb21;
    grad[lay.b2(1)][0] = gb21;
}

/// One lane's agent while it trains: its own parameters (single-agent layout), optimiser,
/// and the record of what it has done so far.
struct LaneAgent {
    id: usize,
    agent: Agent,
    sign: f32,
    norm_exp: i32,
    params: Vec<[f32; 1]>,
    opt: Optimizer<f32, 1>,
    /// The critic φ and its optimiser (`baseline: critic`; empty otherwise).
    critic: Vec<[f32; 1]>,
    critic_opt: Optimizer<f32, 1>,
    /// Its E-step weights by steps left, for environments with [`Env::UNIT_REWARD`].
    unit_w: UnitRewardWeights,
    lengths: Vec<u32>,
    returns: Vec<f64>,
    env_steps: u64,
    /// Training episodes finished (= index of the episode the lane is running).
    episode: usize,
}

impl LaneAgent {
    fn outcome(self, diverged: bool) -> TrainOutcome {
        TrainOutcome {
            lengths: self.lengths,
            returns: self.returns,
            status: if diverged {
                Status::Diverged
            } else {
                Status::Ok
            },
            params: if diverged {
                Vec::new()
            } else {
                self.params.iter().map(|v| v[0].to_f64()).collect()
            },
            env_steps: self.env_steps,
        }
    }
}

/// The per-lane-clock trainer behind [`train_queue`], for any N and K.
///
/// Every lane runs its own agent's episodes back to back on its own clock. When lane l's
/// episode ends it is stored in the lane's iteration buffer; when that makes N episodes,
/// lane l does its iteration at once, top to bottom:
/// 1. E-step weights over its N episodes ([`step_weights`]: batch baselines see all N);
///    with the critic: V_{φ^k}(s_t) subtracted, then `critic_steps` critic steps on
///    (s_t, y_t) ([`critic_m_step`]);
/// 2. M-step: K gradient and optimiser steps on that fixed sample ([`lane_m_step`]),
///    accumulating the gradient in episode order, step order within an episode;
/// 3. its next episode (θ^{k+1}), or, if the agent is done or diverged, the next agent
///    from the queue (fresh parameters, critic and optimisers, its own streams).
///
/// An agent goes through the same operations whatever its lane and whatever else trains
/// beside it (its episode e draws from (seed, train, e) with θ^{⌊e/N⌋}), so its outcome is
/// that of the agent trained alone; the lanes only stop waiting for each other.
#[inline(always)]
fn train_queue_body<const L: usize>(
    cfg: &RunConfig,
    next: &mut dyn FnMut() -> Option<(usize, Agent)>,
    done: &mut dyn FnMut(usize, TrainOutcome),
) -> LaneSteps {
    train_lanes_body::<L>(cfg, &mut QueueSource { next, done })
}

/// [`train_queue_body`] on any [`LaneSource`].
#[inline(always)]
fn train_lanes_body<const L: usize>(cfg: &RunConfig, src: &mut dyn LaneSource) -> LaneSteps {
    // Both environments are compiled into every ISA wrapper; the choice is made once per
    // queue, never inside the lane loops.
    match cfg.env {
        EnvKind::Cartpole => train_env::<L, CartPole<f32, L>>(cfg, &cfg.train_model, src),
        EnvKind::RiskyChain => train_env::<L, RiskyChain<f32, L>>(cfg, &cfg.chain, src),
    }
}

/// [`train_queue_body`] on environment `E` built from `model`.
#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn train_env<const L: usize, E: Env<f32, L>>(
    cfg: &RunConfig,
    model: &E::Model,
    src: &mut dyn LaneSource,
) -> LaneSteps {
    let lay = Layout::new(cfg.hidden as usize);
    let np = lay.n_params();
    let use_critic = cfg.baseline == Baseline::Critic;
    let clay = CriticLayout::new(cfg.critic_hidden as usize);
    let cnp = if use_critic { clay.n_params() } else { 0 };
    let adam = AdamParams {
        beta1: cfg.adam_beta1,
        beta2: cfg.adam_beta2,
        eps: cfg.adam_eps,
    };
    let n_ep = cfg.episodes_per_iter as usize;
    let t_max = cfg.max_steps as usize;
    let iters = cfg.iterations() as usize;
    // Lane l's iteration buffer: its N episodes' steps back to back at `l·cap ..`.
    let cap = n_ep * t_max;
    let mut scratch = LaneScratch::<f32>::new(lay);
    scratch.c = vec![0.0; cap];
    let mut obs_buf = vec![[0.0f32; 4]; L * (cap + 1)];
    let mut right_buf = vec![false; L * (cap + 1)];
    let mut d_buf = vec![0.0f32; L * (cap + 1)];
    // Per-step rewards and their reward-to-go: not needed with +1 rewards (weights by steps
    // left, [`UnitRewardWeights`]).
    let rcap = if E::UNIT_REWARD { 0 } else { cap };
    let mut rew_buf = vec![0.0f64; L * rcap];
    let mut reward = [0.0f64; L];
    let mut w_buf = vec![0.0f32; cap];
    // The iteration's reward-to-go and f64 weights (scratch, reused every iteration).
    let mut rtg_buf = vec![0.0f64; rcap];
    let mut w64: Vec<f64> = Vec::with_capacity(cap);
    let mut bcs = BiasCorrections::new(adam);
    // Critic scratch: V_φ(s_t), the targets y_t, the critic's gradient.
    let (ccap, cgrad) = if use_critic { (cap, cnp) } else { (0, 0) };
    let mut v_buf = vec![0.0f32; ccap];
    let mut y_buf = vec![0.0f32; ccap];
    let mut cgrad_buf = vec![[0.0f32; 1]; cgrad];
    let mut fill = [0usize; L];
    // Where lane l's next step goes in the iteration buffers: l·(cap + 1) + fill[l] + the
    // episode's steps so far. Every lane writes every step, without a branch (a lane with
    // no agent writes into its own region, which nothing reads; the extra slot per lane
    // takes a finished lane's writes).
    let stride = cap + 1;
    let mut wpos: [usize; L] = std::array::from_fn(|l| l * stride);
    let mut pre = vec![[0.0f32; L]; lay.hidden];
    let mut params: Vec<[f32; L]> = vec![[0.0; L]; np];
    let mut lanes: Vec<Option<LaneAgent>> = (0..L).map(|_| None).collect();
    // Bit l set: lane l holds an agent (counted every step; `lanes` holds large structs).
    const { assert!(L <= 64, "a pack's lanes fit a u64 mask") };
    let mut occupied = 0u64;
    // Each lane's episode stream: drawn from for the reset as a scalar rand_xoshiro stream,
    // then continued here for the actions, all lanes at once.
    let mut rngs = LaneStreams::<L>::default();
    let mut env = E::new(model);
    let mut counts = LaneSteps::default();

    // Put the source's next job into lane l (or leave the lane idle): a fresh agent starts
    // episode 0; a migrant resumes at its next episode with its iteration buffer.
    macro_rules! load {
        ($l:expr) => {{
            let l: usize = $l;
            lanes[l] = None;
            occupied &= !(1u64 << l);
            while let Some(job) = src.next() {
                match job {
                    Job::Fresh(id, agent) => {
                        if iters == 0 {
                            src.done(
                                id,
                                TrainOutcome {
                                    lengths: Vec::new(),
                                    returns: Vec::new(),
                                    status: Status::Ok,
                                    params: initial_params(cfg, agent.seed),
                                    env_steps: 0,
                                },
                            );
                            continue;
                        }
                        let init = initial_params(cfg, agent.seed);
                        for (pp, &v) in params.iter_mut().zip(&init) {
                            pp[l] = <f32 as Real>::from_f64(v);
                        }
                        let mut rng = stream(agent.seed, Purpose::Train, 0);
                        env.reset_lane(l, &mut rng, agent.seed, train_env_index(0));
                        rngs.set(l, &rng);
                        fill[l] = 0;
                        wpos[l] = l * stride;
                        occupied |= 1u64 << l;
                        lanes[l] = Some(LaneAgent {
                            id,
                            agent,
                            sign: direction_sign(agent.beta) as f32,
                            norm_exp: norm_exp(cfg, agent.beta),
                            params: init.iter().map(|&v| [<f32 as Real>::from_f64(v)]).collect(),
                            opt: Optimizer::new(cfg.optimizer, adam, np),
                            critic: if use_critic {
                                critic::to_lane(&critic::critic_init(cfg, agent.seed))
                            } else {
                                Vec::new()
                            },
                            critic_opt: Optimizer::new(cfg.optimizer, adam, cnp),
                            unit_w: UnitRewardWeights::new(
                                agent.beta,
                                norm_exp(cfg, agent.beta),
                                cfg.gamma,
                            ),
                            lengths: Vec::with_capacity(cfg.train_episodes as usize),
                            returns: Vec::with_capacity(cfg.train_episodes as usize),
                            env_steps: 0,
                            episode: 0,
                        });
                    }
                    Job::Resume(m) => {
                        let Migrant {
                            la,
                            obs,
                            right,
                            d,
                            rew,
                        } = *m;
                        for (pp, v) in params.iter_mut().zip(&la.params) {
                            pp[l] = v[0];
                        }
                        let (at, n) = (l * stride, obs.len());
                        obs_buf[at..at + n].copy_from_slice(&obs);
                        right_buf[at..at + n].copy_from_slice(&right);
                        d_buf[at..at + n].copy_from_slice(&d);
                        if !E::UNIT_REWARD {
                            rew_buf[l * cap..l * cap + n].copy_from_slice(&rew);
                        }
                        fill[l] = n;
                        wpos[l] = l * stride + n;
                        let (seed, e) = (la.agent.seed, la.episode as u64);
                        let mut rng = stream(seed, Purpose::Train, e);
                        env.reset_lane(l, &mut rng, seed, train_env_index(e));
                        rngs.set(l, &rng);
                        occupied |= 1u64 << l;
                        lanes[l] = Some(la);
                    }
                }
                break;
            }
        }};
    }
    for l in 0..L {
        load!(l);
    }
    // Lanes still to leave for the source's hand-over: each at its next episode end. Once
    // a hand-over is asked for the pack loads no agent again (`closed`).
    let mut to_hand = 0usize;
    let mut closed = false;
    // A lane left for the hand-over (handed, or done with its last episode).
    macro_rules! left {
        () => {{
            to_hand -= 1;
            if to_hand == 0 {
                src.handover_ended();
            }
        }};
    }

    while env.any_alive() {
        let obs = env.obs();
        let d = policy::forward(lay, &params, &obs, &mut pre);
        let right = choose_actions(&d, &mut rngs, false);
        let was_alive = *env.alive();
        let steps_before = *env.steps();
        let mut obs_l = [[0.0f32; 4]; L];
        for l in 0..L {
            obs_l[l] = [obs[0][l], obs[1][l], obs[2][l], obs[3][l]];
        }
        for l in 0..L {
            let at = wpos[l];
            obs_buf[at] = obs_l[l];
            right_buf[at] = right[l];
            d_buf[at] = d[l];
        }
        for l in 0..L {
            wpos[l] += was_alive[l] as usize;
        }
        counts.alive += env.step(&right, cfg.max_steps, &mut reward) as u64;
        counts.computed += L as u64;
        if !E::UNIT_REWARD {
            for l in 0..L {
                if was_alive[l] {
                    rew_buf[l * cap + fill[l] + steps_before[l] as usize] = reward[l];
                }
            }
        }
        let mut ended = ended_lanes(&was_alive, env.alive());
        while ended != 0 {
            let l = ended.trailing_zeros() as usize;
            ended &= ended - 1;
            let la = lanes[l].as_mut().expect("a running lane has an agent");
            let len = env.steps()[l] as usize;
            let ep_at = l * cap + fill[l];
            la.lengths.push(len as u32);
            la.returns.push(if E::UNIT_REWARD {
                // Σ of len ones in f64, exactly.
                len as f64
            } else {
                rew_buf[ep_at..ep_at + len].iter().fold(0.0, |a, &r| a + r)
            });
            la.env_steps += len as u64;
            la.episode += 1;
            fill[l] += len;
            if la.episode.is_multiple_of(n_ep) {
                // ---- Lane l's iteration k: E-step weights, baseline, M-step.
                let k = la.episode / n_ep - 1;
                let lens = &la.lengths[la.lengths.len() - n_ep..];
                if E::UNIT_REWARD {
                    la.unit_w
                        .weights_into(lens, cfg.weighting, cfg.baseline, &mut w64);
                } else {
                    let mut at = 0;
                    for &n in lens {
                        let ep = l * cap + at..l * cap + at + n as usize;
                        reward_to_go_rewards_into(&rew_buf[ep], cfg.gamma, &mut rtg_buf[at..]);
                        at += n as usize;
                    }
                    step_weights_into(
                        &rtg_buf[..at],
                        lens,
                        la.agent.beta,
                        cfg.weighting,
                        la.norm_exp,
                        cfg.baseline,
                        &mut w64,
                    );
                }
                let w = &w64;
                let steps = fill[l];
                let red = match cfg.reduce {
                    Reduce::Sum => 1.0,
                    Reduce::Mean => 1.0 / steps.max(1) as f64,
                };
                let base = l * stride;
                let mut critic_diverged = false;
                if use_critic {
                    // Subtract-then-fit: the baseline is V_{φ^k}, fitted on earlier
                    // iterations only; then φ^k → φ^{k+1} on this sample's targets y_t.
                    let obs = &obs_buf[base..base + steps];
                    critic::values(clay, &la.critic, obs, &mut v_buf[..steps]);
                    for ((wt, yt), (&y, &v)) in w_buf
                        .iter_mut()
                        .zip(y_buf.iter_mut())
                        .zip(w.iter().zip(&v_buf[..steps]))
                    {
                        *yt = y as f32;
                        *wt = ((y - v as f64) * red) as f32;
                    }
                    critic_diverged = critic_m_step(
                        clay,
                        cfg,
                        &mut la.critic,
                        &mut la.critic_opt,
                        obs,
                        &y_buf[..steps],
                        &v_buf[..steps],
                        &mut cgrad_buf,
                        k,
                        &mut bcs,
                    );
                } else {
                    for (wt, &v) in w_buf.iter_mut().zip(w.iter()) {
                        *wt = (v * red) as f32;
                    }
                }
                let finite = w.iter().fold(true, |ok, v| ok & v.is_finite())
                    && (!use_critic
                        || w_buf[..steps].iter().fold(true, |ok, v| ok & v.is_finite()));
                fill[l] = 0;
                wpos[l] = l * stride;
                let diverged = !finite
                    || critic_diverged
                    || lane_m_step(
                        lay,
                        cfg,
                        la.sign,
                        &mut la.params,
                        &mut la.opt,
                        &obs_buf[base..base + steps],
                        &right_buf[base..base + steps],
                        &d_buf[base..base + steps],
                        &w_buf[..steps],
                        &mut scratch,
                        k,
                        &mut bcs,
                    );
                if diverged || la.episode == iters * n_ep {
                    let la = lanes[l].take().expect("lane has an agent");
                    occupied &= !(1u64 << l);
                    let id = la.id;
                    src.done(id, la.outcome(diverged));
                    if to_hand > 0 {
                        left!();
                    } else if !closed {
                        load!(l);
                    }
                    continue;
                }
                for (pp, v) in params.iter_mut().zip(&la.params) {
                    pp[l] = v[0];
                }
            }
            if to_hand > 0 {
                // Between two episodes: the agent leaves with its iteration buffer.
                let la = lanes[l].take().expect("lane has an agent");
                occupied &= !(1u64 << l);
                let (at, n) = (l * stride, fill[l]);
                fill[l] = 0;
                wpos[l] = l * stride;
                src.handed(Migrant {
                    la,
                    obs: obs_buf[at..at + n].to_vec(),
                    right: right_buf[at..at + n].to_vec(),
                    d: d_buf[at..at + n].to_vec(),
                    rew: if E::UNIT_REWARD {
                        Vec::new()
                    } else {
                        rew_buf[l * cap..l * cap + n].to_vec()
                    },
                });
                left!();
                continue;
            }
            let mut rng = stream(la.agent.seed, Purpose::Train, la.episode as u64);
            env.reset_lane(
                l,
                &mut rng,
                la.agent.seed,
                train_env_index(la.episode as u64),
            );
            rngs.set(l, &rng);
        }
        if to_hand == 0 {
            if !closed {
                let live = occupied.count_ones() as usize;
                if live < L && src.ready() {
                    for l in 0..L {
                        if lanes[l].is_none() {
                            load!(l);
                        }
                    }
                }
            }
            let live = occupied.count_ones() as usize;
            if L > 1 && live > 0 {
                to_hand = src.hand_over(live, L).min(live);
                closed |= to_hand > 0;
            }
        }
    }
    counts
}
