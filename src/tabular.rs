//! Exact evaluation of a policy on a tabular environment: its whole return distribution,
//! and from it the criterion of the paper's eq. 5 (CE_β = (1/β)·log E[e^{βR}], the mean
//! at β = 0), the σ-quantile and the probability of a fall — without Monte-Carlo noise.
//!
//! An environment with an exact model implements [`Tabular`]: a finite set of states, a
//! finite set of actions, and for each (state, action) the outcomes with their
//! probabilities, rewards and next states. A policy is any π(a | s), stationary in time
//! (what an MLP policy of the state's observation is). [`return_distribution`] propagates
//! the start state's probability mass forward step by step over (state, return so far),
//! merging equal returns, until every path has ended (a terminal outcome, or truncation at
//! `max_steps`), so the result is the exact law of the undiscounted return R = Σ_t r_t.
//!
//! Against the exact optimum ([`crate::solve`]) this says how far an agent is from it: the
//! CE loss `CE*_β − CE_β(π) ≥ 0`. Because the exponential criterion is time-consistent, a
//! deterministic policy whose CE from the start equals the optimum's is optimal at every
//! state it reaches with positive probability ([`is_optimal`]); agreement of actions at
//! positions nobody reaches says nothing about value.

use crate::risky_chain::Chain;
use crate::solve::dist_stats;

/// One outcome of taking an action in a state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Outcome {
    /// Its probability.
    pub p: f64,
    pub reward: f64,
    /// The next state, or `None` when the episode ends with this step.
    pub next: Option<usize>,
    /// The episode ends in a fall (a failure the environment reports as such).
    pub fall: bool,
}

/// An environment with an exact model.
pub trait Tabular {
    fn n_states(&self) -> usize;
    fn n_actions(&self) -> usize;
    /// The (deterministic) start state.
    fn start(&self) -> usize;
    /// The outcomes of action `a` in state `s`; their probabilities sum to 1.
    fn outcomes(&self, s: usize, a: usize) -> Vec<Outcome>;
}

/// risky_chain ([`crate::risky_chain`]): states are the positions 0 … n − 1; action 0 walks
/// (one position, reward −1), action 1 runs (two positions, reward −1, or with probability
/// p a fall: reward −F, the episode ends); reaching or passing n ends the episode.
impl Tabular for Chain {
    fn n_states(&self) -> usize {
        self.chain_length as usize
    }
    fn n_actions(&self) -> usize {
        2
    }
    fn start(&self) -> usize {
        0
    }
    fn outcomes(&self, s: usize, a: usize) -> Vec<Outcome> {
        let n = self.chain_length as usize;
        let to = |k: usize| (s + k < n).then_some(s + k);
        if a == 0 {
            return vec![Outcome {
                p: 1.0,
                reward: -1.0,
                next: to(1),
                fall: false,
            }];
        }
        let p = self.fall_prob;
        let mut out = vec![Outcome {
            p: 1.0 - p,
            reward: -1.0,
            next: to(2),
            fall: false,
        }];
        if p > 0.0 {
            out.push(Outcome {
                p,
                reward: -self.fall_penalty,
                next: None,
                fall: true,
            });
        }
        out
    }
}

/// The exact law of a policy's return from the start state.
#[derive(Clone, Debug, PartialEq)]
pub struct ReturnDistribution {
    /// (return, probability), ascending in return, equal returns merged.
    pub atoms: Vec<(f64, f64)>,
    /// Probability that the episode ends in a fall.
    pub fall_prob: f64,
}

/// The return distribution of policy `pi` (`pi(s, a)` = π(a | s)) from the start state,
/// with episodes truncated after `max_steps` steps.
///
/// Mass is kept per (state, return so far); at each step every such entry is split over
/// the actions and their outcomes, and entries that meet again are merged in a fixed
/// order (sorted by state and return), so the result does not depend on hashing.
pub fn return_distribution<M: Tabular + ?Sized>(
    m: &M,
    pi: &dyn Fn(usize, usize) -> f64,
    max_steps: u32,
) -> ReturnDistribution {
    let mut live: Vec<(usize, f64, f64)> = vec![(m.start(), 0.0, 1.0)];
    let mut ended: Vec<(f64, f64)> = Vec::new();
    let mut fall_prob = 0.0;
    for _ in 0..max_steps {
        if live.is_empty() {
            break;
        }
        let mut next: Vec<(usize, f64, f64)> = Vec::with_capacity(live.len() * 2);
        for &(s, ret, q) in &live {
            for a in 0..m.n_actions() {
                let pa = pi(s, a);
                if pa <= 0.0 {
                    continue;
                }
                for o in m.outcomes(s, a) {
                    let mass = q * pa * o.p;
                    if mass <= 0.0 {
                        continue;
                    }
                    let r = ret + o.reward;
                    match o.next {
                        Some(s2) => next.push((s2, r, mass)),
                        None => {
                            ended.push((r, mass));
                            if o.fall {
                                fall_prob += mass;
                            }
                        }
                    }
                }
            }
        }
        next.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)));
        live.clear();
        for e in next {
            match live.last_mut() {
                Some(last) if last.0 == e.0 && last.1 == e.1 => last.2 += e.2,
                _ => live.push(e),
            }
        }
    }
    // Truncated: what is still running after max_steps steps.
    ended.extend(live.iter().map(|&(_, r, q)| (r, q)));
    ended.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut atoms: Vec<(f64, f64)> = Vec::with_capacity(ended.len());
    for (r, q) in ended {
        match atoms.last_mut() {
            Some(last) if last.0 == r => last.1 += q,
            _ => atoms.push((r, q)),
        }
    }
    ReturnDistribution { atoms, fall_prob }
}

/// A policy's exact statistics at one β.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PolicyValue {
    /// CE_β of the return (eq. 5; the mean at β = 0).
    pub ce: f64,
    pub mean: f64,
    /// σ-quantile inf{x : P(R ≤ x) > σ}, the report's definition.
    pub quantile: f64,
    pub fall_prob: f64,
}

/// The exact statistics of policy `pi` at `beta` ([`return_distribution`], then
/// [`dist_stats`], the same statistics `rsem solve` gives the optimum).
pub fn evaluate<M: Tabular + ?Sized>(
    m: &M,
    pi: &dyn Fn(usize, usize) -> f64,
    max_steps: u32,
    beta: f64,
    sigma: f64,
) -> PolicyValue {
    let d = return_distribution(m, pi, max_steps);
    let (mean, quantile, ce) = dist_stats(&d.atoms, beta, sigma);
    PolicyValue {
        ce,
        mean,
        quantile,
        fall_prob: d.fall_prob,
    }
}

/// The greedy (arg-max, ties to the lower action) deterministic policy of a stochastic one.
pub fn greedy(probs: &[Vec<f64>]) -> Vec<usize> {
    probs
        .iter()
        .map(|p| {
            p.iter()
                .enumerate()
                .fold((0, f64::NEG_INFINITY), |best, (a, &x)| {
                    if x > best.1 {
                        (a, x)
                    } else {
                        best
                    }
                })
                .0
        })
        .collect()
}

/// Relative CE loss below which a policy counts as optimal: rounding of two evaluations of
/// the same distribution, far below any difference between two policies' values.
pub const OPTIMAL_TOL: f64 = 1e-9;

/// Whether a policy whose CE is `ce` attains the optimum `optimum_ce`. For a deterministic
/// policy this is optimality at every state it reaches (time consistency of CE_β).
pub fn is_optimal(optimum_ce: f64, ce: f64) -> bool {
    optimum_ce - ce <= OPTIMAL_TOL * (1.0 + optimum_ce.abs())
}
