//! The Monte-Carlo EM trainer: risk-sensitive REINFORCE (the paper's Theorem 1).
//!
//! One iteration k, for every agent of a SIMD pack at once:
//! 1. **E-step** — sample N episodes with θ^k and weight every step (eq. 8, or eq. 9 with
//!    `weighting: trajectory`):
//!    w_t = e^{βR_t} for β ≠ 0, and w_t = R_t for β = 0 (REINFORCE), where R_t is the
//!    discounted reward-to-go. Optional log-space normalisation and baselines
//!    ([`step_weights`]).
//! 2. **M-step** — K gradient steps on L(θ) = Σ_{i,t} w_{i,t} log π_θ(a_{i,t}|s_{i,t})
//!    over that *fixed* sample, each recomputing log π under the current θ. β > 0 ascends
//!    L (maximise log p(O), eq. 6); β < 0 descends it (minimise log p(O′), eq. 7); so the
//!    step direction is sign(β)·∇L, and +∇L for β = 0.
//!
//! N = 1, K = 1 with SGD is exactly update (8) in its summed form
//! θ ← θ + α·sign(β)·Σ_t e^{βR_t}∇log π(a_t|s_t) (`tests/em.rs` checks it to the bit).
//!
//! Layout: a *pack* of up to [`LANES`] agents runs one agent per lane, each with its own
//! weights (lane-minor), its own β and seed, and its own random streams ([`crate::rng`]).
//! Lanes never read each other's data, so a pack's results equal each agent run alone.
//! With N = 1 (the paper's protocol) lanes run on their own clocks: a lane whose episode
//! ends does its M-step at once (vectorised along the hidden units) and starts its next
//! episode while the others keep stepping; with N > 1 the pack's E-steps and M-steps run in
//! lockstep. Both give the same bits (`tests/lanes.rs`).

use crate::cartpole::{reset_state, Batch, LanePhysics};
use crate::config::{Baseline, Reduce, RunConfig, Status, Weighting};
use crate::optim::{step_size, AdamParams, Optimizer};
use crate::policy::{self, Layout};
use crate::real::Real;
use crate::rng::{stream, Purpose, Stream};
use crate::simd::{isa_dispatch, Isa};
use ndarray::Array2;
use rand_core::Rng;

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

/// Weights of one agent's E-step batch: `rtg[i][t]` is episode i's reward-to-go.
///
/// - β ≠ 0: w = e^{βR} (with `normalize`, e^{βR − logmeanexp(βR)} over the batch's steps,
///   which cannot overflow or underflow for any β and, being a positive rescaling, changes
///   nothing under Adam but ε-level effects);
/// - β = 0: w = R (normalisation does not apply);
/// - R is R_t (`RewardToGo`) or the whole return R_0 on every step (`Trajectory`);
/// - then the baseline: w − mean(w), or (w − mean(w))/(std(w) + ε) with the unbiased std
///   and ε = f32::EPSILON as in PyTorch's REINFORCE example.
pub fn step_weights(
    rtg: &[Vec<f64>],
    beta: f64,
    weighting: Weighting,
    normalize: bool,
    baseline: Baseline,
) -> Vec<Vec<f64>> {
    let ret = |ep: &Vec<f64>, t: usize| match weighting {
        Weighting::RewardToGo => ep[t],
        Weighting::Trajectory => ep[0],
    };
    let mut w: Vec<Vec<f64>> = if beta == 0.0 {
        rtg.iter()
            .map(|ep| (0..ep.len()).map(|t| ret(ep, t)).collect())
            .collect()
    } else {
        let shift = if normalize {
            let xs: Vec<f64> = rtg
                .iter()
                .flat_map(|ep| (0..ep.len()).map(move |t| beta * ret(ep, t)))
                .collect();
            log_mean_exp(&xs)
        } else {
            0.0
        };
        rtg.iter()
            .map(|ep| {
                (0..ep.len())
                    .map(|t| (beta * ret(ep, t) - shift).exp())
                    .collect()
            })
            .collect()
    };
    if baseline != Baseline::None {
        let n: usize = w.iter().map(|e| e.len()).sum();
        if n > 0 {
            let mean = w.iter().flatten().sum::<f64>() / n as f64;
            let scale = if baseline == Baseline::Standardize {
                let ss: f64 = w.iter().flatten().map(|v| (v - mean) * (v - mean)).sum();
                let std = if n > 1 {
                    (ss / (n - 1) as f64).sqrt()
                } else {
                    0.0
                };
                1.0 / (std + f32::EPSILON as f64)
            } else {
                1.0
            };
            for v in w.iter_mut().flatten() {
                *v = (*v - mean) * scale;
            }
        }
    }
    w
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
    /// Length (= undiscounted return) of every training episode, in order. Stops at the
    /// episode whose update diverged.
    pub lengths: Vec<u32>,
    pub status: Status,
    /// Final parameters (single-agent flat layout, see [`crate::policy`]).
    pub params: Vec<f64>,
    /// Real (alive) environment transitions during training.
    pub env_steps: u64,
}

/// Trajectory buffers of one E-step for a pack: N episodes × T steps, each element one
/// value per lane. Dead steps (after a lane's episode ended) hold frozen states and zero
/// weight, so they add exactly nothing to the gradient.
struct Trajectories<T, const L: usize> {
    obs: Array2<[[T; L]; 4]>,
    right: Array2<[bool; L]>,
    weight: Array2<[T; L]>,
    /// Steps actually stored per episode (max over lanes).
    span: Vec<usize>,
    len: Vec<[u32; L]>,
    /// The rollout's forward pass (see [`Record`]): `pre` at `((n·T) + t)·H + j`, `d` at
    /// `n·T + t`.
    pre: Vec<[T; L]>,
    d: Vec<[T; L]>,
}

/// Where a rollout records episode row `n`: observations, actions, and the forward pass's
/// hidden pre-activations (`pre`, H per step) and logit differences (`d`).
///
/// Why record the forward pass: θ does not change between the E-step rollout and the first
/// M-step gradient, so that gradient needs exactly the activations the rollout computed —
/// the same function on the same inputs, hence the same bits. Keeping them saves the
/// M-step its forward pass (≈ a third of its work when K = 1). Cost: H + 1 lane vectors
/// per step, 1.1 KiB per step for H = 16 and 16 lanes (≈ 220 KiB per episode of 200 steps).
pub(crate) struct Record<'a, T, const L: usize> {
    pub obs: &'a mut Array2<[[T; L]; 4]>,
    pub right: &'a mut Array2<[bool; L]>,
    /// Row n's pre-activations, step-major: step t's H units at `t·H ..`.
    pub pre: &'a mut [[T; L]],
    /// Row n's logit differences, one per step.
    pub d: &'a mut [[T; L]],
    pub n: usize,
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
    rngs: &mut [Stream; L],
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
        let mut u = [T::ZERO; L];
        for (ul, rng) in u.iter_mut().zip(rngs.iter_mut()) {
            *ul = T::unit_from_bits(rng.next_u64());
        }
        for l in 0..L {
            right[l] = u[l] < p[l];
        }
    }
    right
}

/// Run one episode per lane in lockstep with the current policy, recording into row `n` of
/// the buffers when given. Each lane's stream is its own (seed, purpose, episode) stream:
/// it first draws the reset state, then one uniform per step for the action.
/// Returns each lane's episode length.
#[allow(clippy::too_many_arguments)]
#[inline(always)] // compiled inside each ISA wrapper (see `crate::simd`)
pub(crate) fn rollout<T: Real, const L: usize>(
    lay: Layout,
    params: &[[T; L]],
    phys: &LanePhysics<T>,
    max_steps: u32,
    rngs: &mut [Stream; L],
    greedy: bool,
    pre: &mut [[T; L]],
    mut record: Option<Record<'_, T, L>>,
) -> ([u32; L], usize) {
    let mut b = Batch::<T, L>::default();
    for (l, rng) in rngs.iter_mut().enumerate() {
        b.reset_lane(l, &reset_state(rng));
    }
    let mut t = 0usize;
    while b.any_alive() {
        let obs = [b.x, b.x_dot, b.theta, b.theta_dot];
        let h = lay.hidden;
        let pre_t = match record.as_mut() {
            Some(rec) => &mut rec.pre[t * h..(t + 1) * h],
            None => &mut *pre,
        };
        let d = policy::forward(lay, params, &obs, pre_t);
        let right = choose_actions(&d, rngs, greedy);
        if let Some(rec) = record.as_mut() {
            rec.obs[[rec.n, t]] = obs;
            rec.right[[rec.n, t]] = right;
            rec.d[t] = d;
        }
        b.step(&right, phys, max_steps);
        t += 1;
    }
    (b.steps, t)
}

/// Train a pack of agents that share `cfg` except for seed and β.
///
/// `agents.len()` may be below `L`: empty lanes replay the first agent and are dropped.
/// Runs on the best instruction set of this CPU ([`Isa::selected`]); the result is the same
/// on every one ([`train_pack_on`]).
pub fn train_pack<const L: usize>(cfg: &RunConfig, agents: &[Agent]) -> Vec<TrainOutcome> {
    train_pack_on::<L>(Isa::selected(), cfg, agents)
}

isa_dispatch! {
    /// [`train_pack`] compiled for a given instruction set (bit-identical results on all).
    pub fn train_pack_on<const L: usize>(cfg: &RunConfig, agents: &[Agent]) -> Vec<TrainOutcome>
        => train_pack_body
}

#[inline(always)]
fn train_pack_body<const L: usize>(cfg: &RunConfig, agents: &[Agent]) -> Vec<TrainOutcome> {
    assert!(!agents.is_empty() && agents.len() <= L);
    if cfg.episodes_per_iter == 1 {
        train_pack_lanes::<L>(cfg, agents)
    } else {
        train_pack_lockstep_body::<L>(cfg, agents)
    }
}

/// The lockstep trainer (every lane waits for the pack's longest episode before the
/// M-step), which `train_pack` uses for N > 1, on the portable path, for any N. Kept public
/// so that tests can check the per-lane-clock trainer (N = 1) against it to the bit.
#[doc(hidden)]
pub fn train_pack_lockstep<const L: usize>(cfg: &RunConfig, agents: &[Agent]) -> Vec<TrainOutcome> {
    train_pack_lockstep_body::<L>(cfg, agents)
}

/// Lockstep E-step and M-step for a pack (any N): see [`train_pack_body`].
#[inline(always)]
fn train_pack_lockstep_body<const L: usize>(
    cfg: &RunConfig,
    agents: &[Agent],
) -> Vec<TrainOutcome> {
    assert!(!agents.is_empty() && agents.len() <= L);
    let lane_agent: [Agent; L] = std::array::from_fn(|l| agents[l.min(agents.len() - 1)]);
    let lay = Layout::new(cfg.hidden as usize);
    let np = lay.n_params();
    let inits: [Vec<f64>; L] = std::array::from_fn(|l| initial_params(cfg, lane_agent[l].seed));
    let mut params: Vec<[f32; L]> = policy::pack(&inits);
    let mut opt = Optimizer::<f32, L>::new(
        cfg.optimizer,
        AdamParams {
            beta1: cfg.adam_beta1,
            beta2: cfg.adam_beta2,
            eps: cfg.adam_eps,
        },
        np,
    );
    let phys = LanePhysics::<f32>::new(&cfg.train_model);
    let n_ep = cfg.episodes_per_iter as usize;
    let t_max = cfg.max_steps as usize;
    let mut tr = Trajectories::<f32, L> {
        obs: Array2::from_elem((n_ep, t_max), [[0.0; L]; 4]),
        right: Array2::from_elem((n_ep, t_max), [false; L]),
        weight: Array2::from_elem((n_ep, t_max), [0.0; L]),
        span: vec![0; n_ep],
        len: vec![[0; L]; n_ep],
        pre: vec![[0.0; L]; n_ep * t_max * lay.hidden],
        d: vec![[0.0; L]; n_ep * t_max],
    };
    let mut pre = vec![[0.0f32; L]; lay.hidden];
    let mut grad = vec![[0.0f32; L]; np];
    let mut lengths: [Vec<u32>; L] =
        std::array::from_fn(|_| Vec::with_capacity(cfg.train_episodes as usize));
    let mut diverged = [false; L];
    let mut env_steps = [0u64; L];
    let signs: [f32; L] = std::array::from_fn(|l| direction_sign(lane_agent[l].beta) as f32);

    for k in 0..cfg.iterations() as usize {
        // ---- E-step: sample N episodes with θ^k.
        for n in 0..n_ep {
            let episode = (k * n_ep + n) as u64;
            let mut rngs: [Stream; L] =
                std::array::from_fn(|l| stream(lane_agent[l].seed, Purpose::Train, episode));
            let (len, span) = rollout(
                lay,
                &params,
                &phys,
                cfg.max_steps,
                &mut rngs,
                false,
                &mut pre,
                Some(Record {
                    obs: &mut tr.obs,
                    right: &mut tr.right,
                    pre: &mut tr.pre[n * t_max * lay.hidden..(n + 1) * t_max * lay.hidden],
                    d: &mut tr.d[n * t_max..(n + 1) * t_max],
                    n,
                }),
            );
            tr.len[n] = len;
            tr.span[n] = span;
        }
        // Weights per lane (f64 scalar math, O(steps) — negligible next to the M-step).
        for l in 0..L {
            let rtg: Vec<Vec<f64>> = (0..n_ep)
                .map(|n| reward_to_go(tr.len[n][l] as usize, cfg.gamma))
                .collect();
            let w = step_weights(
                &rtg,
                lane_agent[l].beta,
                cfg.weighting,
                cfg.normalize,
                cfg.baseline,
            );
            let steps: usize = rtg.iter().map(|e| e.len()).sum();
            let red = match cfg.reduce {
                Reduce::Sum => 1.0,
                Reduce::Mean => 1.0 / steps.max(1) as f64,
            };
            let finite = w.iter().flatten().all(|v| v.is_finite());
            for (n, wn) in w.iter().enumerate() {
                for t in 0..tr.span[n] {
                    tr.weight[[n, t]][l] = wn.get(t).map_or(0.0, |&v| (v * red) as f32);
                }
                if !diverged[l] {
                    lengths[l].push(tr.len[n][l]);
                    env_steps[l] += tr.len[n][l] as u64;
                }
            }
            diverged[l] |= !finite;
        }
        // ---- M-step: K gradient steps on the fixed sample.
        let h = lay.hidden;
        for m in 0..cfg.m_steps {
            grad.iter_mut().for_each(|g| *g = [0.0; L]);
            for n in 0..n_ep {
                for t in 0..tr.span[n] {
                    let obs = &tr.obs[[n, t]];
                    let at = n * t_max + t;
                    // First gradient step: θ is the rollout's θ, so its forward pass is the
                    // one recorded (same bits). Later steps (K > 1) recompute it under the
                    // updated θ.
                    let (pre_t, d) = if m == 0 {
                        (&tr.pre[at * h..(at + 1) * h], tr.d[at])
                    } else {
                        let d = policy::forward(lay, &params, obs, &mut pre);
                        (&pre[..], d)
                    };
                    policy::accumulate_grad(
                        lay,
                        &params,
                        obs,
                        pre_t,
                        &d,
                        &tr.right[[n, t]],
                        &tr.weight[[n, t]],
                        &mut grad,
                    );
                }
            }
            for g in grad.iter_mut() {
                for l in 0..L {
                    g[l] *= signs[l];
                }
            }
            let lr = step_size(cfg.lr, cfg.schedule, cfg.lr_decay, opt.steps_taken());
            opt.ascend(&mut params, &grad, lr);
            // Divergence guard: a lane whose gradient or parameters stop being finite is
            // marked diverged; its later episodes are not recorded and it is not tested.
            for (l, div) in diverged.iter_mut().enumerate() {
                *div = *div
                    || grad.iter().any(|g| !g[l].is_finite())
                    || params.iter().any(|p| !p[l].is_finite());
            }
        }
    }
    (0..agents.len())
        .map(|l| TrainOutcome {
            lengths: std::mem::take(&mut lengths[l]),
            status: if diverged[l] {
                Status::Diverged
            } else {
                Status::Ok
            },
            params: if diverged[l] {
                Vec::new()
            } else {
                policy::unpack_lane(&params, l)
            },
            env_steps: env_steps[l],
        })
        .collect()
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
/// of along agents; so the result has the same bits as the lockstep M-step.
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
) -> bool {
    for m in 0..cfg.m_steps {
        if lay.hidden == 16 {
            lane_grad_fixed::<T, 16>(lay, m == 0, p, obs, right, d0, w, &mut s.c, &mut s.grad);
        } else {
            lane_grad(lay, m == 0, p, obs, right, d0, w, s);
        }
        let grad = &mut s.grad;
        for g in grad.iter_mut() {
            g[0] *= sign;
        }
        let lr = step_size(cfg.lr, cfg.schedule, cfg.lr_decay, opt.steps_taken());
        opt.ascend(p, grad, lr);
        if grad.iter().any(|g| !g[0].is_finite()) || p.iter().any(|v| !v[0].is_finite()) {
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
/// Same operations per parameter and step as [`lane_grad`].
#[inline(always)]
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
fn lane_grad_fixed<T: Real, const H: usize>(
    lay: Layout,
    first: bool,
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
    if first {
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
    let (mut gb1, mut g20, mut g21) = ([T::ZERO; H], [T::ZERO; H], [T::ZERO; H]);
    let (mut gb20, mut gb21) = (T::ZERO, T::ZERO);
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
        let ct = if first {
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
        gb20 -= ct;
        for j in 0..H {
            let pj = pre[j];
            let on = pj > T::ZERO;
            let hj = if on { pj } else { T::ZERO };
            g21[j] += ct * hj;
            g20[j] -= ct * hj;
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
        grad[lay.w2(0, j)][0] = g20[j];
        grad[lay.w2(1, j)][0] = g21[j];
    }
    grad[lay.b2(0)][0] = gb20;
    grad[lay.b2(1)][0] = gb21;
}

/// [`train_pack_body`] for N = 1 with per-lane clocks: every lane runs its own agent's
/// episodes back to back; when lane l's episode ends, lane l does its E-step weights, its
/// M-step ([`lane_m_step`]) and its optimiser step at once and starts its next episode,
/// while the other lanes keep stepping. Each agent goes through the same sequence of
/// operations as in the lockstep loop (its episode k draws from its stream (seed, train, k)
/// with θ^k), so the results are the same bits; lanes just stop waiting for the pack's
/// longest episode. A lane whose agent diverged stops (nothing it would compute later is
/// reported), and lanes beyond `agents.len()` never run.
#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn train_pack_lanes<const L: usize>(cfg: &RunConfig, agents: &[Agent]) -> Vec<TrainOutcome> {
    let n = agents.len();
    let lane_agent: [Agent; L] = std::array::from_fn(|l| agents[l.min(n - 1)]);
    let lay = Layout::new(cfg.hidden as usize);
    let np = lay.n_params();
    let inits: [Vec<f64>; L] = std::array::from_fn(|l| initial_params(cfg, lane_agent[l].seed));
    let mut params: Vec<[f32; L]> = policy::pack(&inits);
    let adam = AdamParams {
        beta1: cfg.adam_beta1,
        beta2: cfg.adam_beta2,
        eps: cfg.adam_eps,
    };
    let mut lane_params: Vec<Vec<[f32; 1]>> = (0..n)
        .map(|l| inits[l].iter().map(|&v| [v as f32]).collect())
        .collect();
    let mut opts: Vec<Optimizer<f32, 1>> = (0..n)
        .map(|_| Optimizer::new(cfg.optimizer, adam, np))
        .collect();
    let mut scratch = LaneScratch::<f32>::new(lay);
    scratch.c = vec![0.0; cfg.max_steps as usize];
    let phys = LanePhysics::<f32>::new(&cfg.train_model);
    let t_max = cfg.max_steps as usize;
    let iters = cfg.iterations() as usize;
    let mut obs_buf = vec![[0.0f32; 4]; L * t_max];
    let mut right_buf = vec![false; L * t_max];
    let mut d_buf = vec![0.0f32; L * t_max];
    let mut w_buf = vec![0.0f32; t_max];
    let mut pre = vec![[0.0f32; L]; lay.hidden];
    let mut lengths: Vec<Vec<u32>> = (0..n).map(|_| Vec::with_capacity(iters)).collect();
    let mut diverged = vec![false; n];
    let mut env_steps = vec![0u64; n];
    let signs: [f32; L] = std::array::from_fn(|l| direction_sign(lane_agent[l].beta) as f32);

    let mut b = Batch::<f32, L>::default();
    let mut rngs: [Stream; L] =
        std::array::from_fn(|l| stream(lane_agent[l].seed, Purpose::Train, 0));
    let mut episode = [0usize; L];
    if iters > 0 {
        for (l, rng) in rngs.iter_mut().enumerate().take(n) {
            b.reset_lane(l, &reset_state(rng));
        }
    }
    while b.any_alive() {
        let obs = [b.x, b.x_dot, b.theta, b.theta_dot];
        let d = policy::forward(lay, &params, &obs, &mut pre);
        let right = choose_actions(&d, &mut rngs, false);
        for l in 0..L {
            if b.alive[l] {
                let at = l * t_max + b.steps[l] as usize;
                obs_buf[at] = [obs[0][l], obs[1][l], obs[2][l], obs[3][l]];
                right_buf[at] = right[l];
                d_buf[at] = d[l];
            }
        }
        let was_alive = b.alive;
        b.step(&right, &phys, cfg.max_steps);
        for l in 0..n {
            if !was_alive[l] || b.alive[l] {
                continue;
            }
            // ---- Lane l's episode k ended: E-step weights, M-step, next episode.
            let len = b.steps[l] as usize;
            let rtg = [reward_to_go(len, cfg.gamma)];
            let w = step_weights(
                &rtg,
                lane_agent[l].beta,
                cfg.weighting,
                cfg.normalize,
                cfg.baseline,
            );
            let red = match cfg.reduce {
                Reduce::Sum => 1.0,
                Reduce::Mean => 1.0 / len.max(1) as f64,
            };
            for t in 0..len {
                w_buf[t] = (w[0][t] * red) as f32;
            }
            lengths[l].push(len as u32);
            env_steps[l] += len as u64;
            let finite = w[0].iter().all(|v| v.is_finite());
            let base = l * t_max;
            let div = !finite
                || lane_m_step(
                    lay,
                    cfg,
                    signs[l],
                    &mut lane_params[l],
                    &mut opts[l],
                    &obs_buf[base..base + len],
                    &right_buf[base..base + len],
                    &d_buf[base..base + len],
                    &w_buf[..len],
                    &mut scratch,
                );
            if div {
                diverged[l] = true;
                continue;
            }
            for (pp, v) in params.iter_mut().zip(&lane_params[l]) {
                pp[l] = v[0];
            }
            episode[l] += 1;
            if episode[l] < iters {
                rngs[l] = stream(lane_agent[l].seed, Purpose::Train, episode[l] as u64);
                b.reset_lane(l, &reset_state(&mut rngs[l]));
            }
        }
    }
    (0..n)
        .map(|l| TrainOutcome {
            lengths: std::mem::take(&mut lengths[l]),
            status: if diverged[l] {
                Status::Diverged
            } else {
                Status::Ok
            },
            params: if diverged[l] {
                Vec::new()
            } else {
                lane_params[l].iter().map(|v| v[0].to_f64()).collect()
            },
            env_steps: env_steps[l],
        })
        .collect()
}
