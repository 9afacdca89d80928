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
//! Layout: a *pack* of up to [`LANES`] agents runs in lockstep, one agent per lane, each
//! with its own weights (lane-minor), its own β and seed, and its own random streams
//! ([`crate::rng`]). Lanes never read each other's data, so a pack's results equal each
//! agent run alone.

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
