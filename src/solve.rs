//! The exact risk-sensitive optimum of [`crate::risky_chain`], by backward induction.
//!
//! The criterion is the paper's J_β (eq. 5) on the *undiscounted* return R = Σ_t r_t:
//! maximise `E[e^{βR}]` for β > 0, minimise it for β < 0 (both: maximise the certainty
//! equivalent `CE_β = (1/β)·log E[e^{βR}]`), and maximise `E[R]` for β = 0. The exponential
//! utility makes the problem time-consistent: with W(s, τ) the optimal CE from position s
//! with τ steps to go,
//!
//!   W(s, τ) = max_a CE_β over the outcomes (r, s') of a of r + W(s', τ − 1),
//!
//! W(n, ·) = 0 (goal), W(·, 0) = 0 (truncated), and a fall is terminal with r = −F. CE
//! of a lottery is computed in log space, (1/β)·logΣ_i exp(log p_i + β v_i), so it stays
//! finite for any |β| ≤ 1 and any F (a direct e^{βR} underflows or overflows at |β|·F ≈ 700).
//!
//! Ties go to *walk* (run only when its CE exceeds walk's by more than
//! [`TIE_TOL`]·(1 + |CE_walk|)), so the β = 0 optimum is well defined.
//!
//! Horizon: a step moves at least one position or ends the episode, so from s with
//! τ ≥ n − s steps to go truncation can never bind and W(s, τ) = W(s, n − s). The tables
//! therefore only need τ ≤ min(max_steps, n), and for max_steps ≥ n the optimal policy is
//! stationary along every reachable (position, time) — [`Solution::stationary`] checks it.
//!
//! The trainer weights steps by e^{βR_t} with a γ-discounted reward-to-go (eq. 8, key
//! `gamma`): with γ < 1 it optimises a discounted criterion whose optimum can differ from
//! this one (late step costs and a late fall count less), so compare learning with the exact
//! answer at `gamma: 1`.

use crate::risky_chain::Chain;

/// Relative margin by which running must beat walking to be chosen.
pub const TIE_TOL: f64 = 1e-12;

/// Certainty equivalent of a lottery of values `v_i` with probabilities `p_i` (pairs
/// `(p, v)`; entries with p = 0 are ignored): `E[v]` for β = 0, else `(1/β)·log E[e^{βv}]` in
/// log space.
pub fn certainty_equivalent(lottery: &[(f64, f64)], beta: f64) -> f64 {
    if beta == 0.0 {
        return lottery.iter().map(|&(p, v)| p * v).sum();
    }
    let xs: Vec<f64> = lottery
        .iter()
        .filter(|&&(p, _)| p > 0.0)
        .map(|&(p, v)| p.ln() + beta * v)
        .collect();
    let m = xs.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let s: f64 = xs.iter().map(|x| (x - m).exp()).sum();
    (m + s.ln()) / beta
}

/// The optimum for one β.
#[derive(Clone, Debug, PartialEq)]
pub struct Solution {
    pub beta: f64,
    /// Optimal action at each position 0 … n − 1 with the start-of-episode time-to-go
    /// (`max_steps`): true = run.
    pub run: Vec<bool>,
    /// W(s, max_steps) for each position s: the optimal CE_β (mean for β = 0) from s.
    pub value: Vec<f64>,
    /// Every reachable (position, time-to-go) has the action `run[position]`.
    pub stationary: bool,
    /// The exact return distribution of the optimal policy from position 0: (return,
    /// probability), ascending in return, equal returns merged.
    pub dist: Vec<(f64, f64)>,
    pub mean: f64,
    /// σ-quantile inf{x : P(R ≤ x) > σ} (the report's definition).
    pub quantile: f64,
    /// CE_β of `dist` (the mean for β = 0); equals `value[0]` up to rounding.
    pub ce: f64,
}

/// Optimal actions `table[τ − 1][s]` for τ = 1 … min(max_steps, n), and W at the largest τ.
fn backward(c: &Chain, max_steps: u32, beta: f64) -> (Vec<Vec<bool>>, Vec<f64>) {
    let n = c.chain_length as usize;
    let horizon = (max_steps as usize).min(n);
    let (p, f) = (c.fall_prob, c.fall_penalty);
    // w[s] = W(s, τ − 1), with w[n] = 0 at the goal.
    let mut w = vec![0.0; n + 1];
    let mut table = Vec::with_capacity(horizon);
    for _tau in 1..=horizon {
        let mut next = vec![0.0; n + 1];
        let mut acts = vec![false; n];
        for s in 0..n {
            let walk = -1.0 + w[s + 1];
            let run = certainty_equivalent(&[(1.0 - p, -1.0 + w[(s + 2).min(n)]), (p, -f)], beta);
            let r = run > walk + TIE_TOL * (1.0 + walk.abs());
            acts[s] = r;
            next[s] = if r { run } else { walk };
        }
        w = next;
        table.push(acts);
    }
    (table, w)
}

/// Exact return distribution from position 0 of the policy `act(s, τ)` (true = run), with
/// whether the action along every reachable (s, τ) equals `act(s, max_steps)`.
pub fn policy_distribution(
    c: &Chain,
    max_steps: u32,
    act: impl Fn(usize, u32) -> bool,
) -> (Vec<(f64, f64)>, bool) {
    let n = c.chain_length as usize;
    let (p, f) = (c.fall_prob, c.fall_penalty);
    let mut mass = vec![0.0; n];
    let mut reach = vec![false; n];
    mass[0] = 1.0;
    reach[0] = true;
    let mut out: Vec<(f64, f64)> = Vec::new();
    let mut stationary = true;
    let mut t = 0u32;
    // Every step moves ≥ 1 or ends the episode: at most n iterations.
    while t < max_steps && reach.iter().any(|&r| r) {
        let tau = max_steps - t;
        let mut next = vec![0.0; n];
        let mut next_reach = vec![false; n];
        for s in (0..n).filter(|&s| reach[s]) {
            let run = act(s, tau);
            stationary &= run == act(s, max_steps);
            let m = mass[s];
            let (to, q) = if run {
                if p > 0.0 {
                    out.push((-(t as f64) - f, m * p));
                }
                (s + 2, m * (1.0 - p))
            } else {
                (s + 1, m)
            };
            if to >= n {
                out.push((-((t + 1) as f64), q));
            } else {
                next[to] += q;
                next_reach[to] = true;
            }
        }
        mass = next;
        reach = next_reach;
        t += 1;
    }
    for s in (0..n).filter(|&s| reach[s]) {
        out.push((-(max_steps as f64), mass[s])); // truncated
    }
    out.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut merged: Vec<(f64, f64)> = Vec::with_capacity(out.len());
    for (r, q) in out {
        match merged.last_mut() {
            Some(last) if last.0 == r => last.1 += q,
            _ => merged.push((r, q)),
        }
    }
    (merged, stationary)
}

/// Mean, σ-quantile (inf{x : P(R ≤ x) > σ}, with a 1e-12 allowance for the rounding of the
/// cumulative sum) and CE_β of a distribution of (return, probability), ascending.
pub fn dist_stats(dist: &[(f64, f64)], beta: f64, sigma: f64) -> (f64, f64, f64) {
    let mean = dist.iter().map(|&(r, q)| q * r).sum();
    let mut cum = 0.0;
    let mut quantile = dist.last().map_or(f64::NAN, |d| d.0);
    for &(r, q) in dist {
        cum += q;
        if cum > sigma + 1e-12 {
            quantile = r;
            break;
        }
    }
    let lottery: Vec<(f64, f64)> = dist.iter().map(|&(r, q)| (q, r)).collect();
    (mean, quantile, certainty_equivalent(&lottery, beta))
}

/// The exact optimum for β: actions, values, the return distribution and its statistics.
pub fn solve(c: &Chain, max_steps: u32, beta: f64, sigma: f64) -> Solution {
    let (table, w) = backward(c, max_steps, beta);
    let horizon = table.len() as u32;
    let act = |s: usize, tau: u32| table[(tau.min(horizon) - 1) as usize][s];
    let (dist, stationary) = policy_distribution(c, max_steps, act);
    let (mean, quantile, ce) = dist_stats(&dist, beta, sigma);
    Solution {
        beta,
        run: table[horizon as usize - 1].clone(),
        value: w[..c.chain_length as usize].to_vec(),
        stationary,
        dist,
        mean,
        quantile,
        ce,
    }
}

/// A β at which the start-of-episode optimal policy changes.
#[derive(Clone, Debug, PartialEq)]
pub struct SwitchPoint {
    /// Within 1e-9 of the change (bisection).
    pub beta: f64,
    pub before: Vec<bool>,
    pub after: Vec<bool>,
}

/// The βs in [lo, hi] where the optimal policy (at time-to-go `max_steps`) changes: a scan
/// of `scan` equal intervals, then bisection of every interval whose ends differ. (Two
/// changes inside one scan interval would show as one; the scan is fine enough for the
/// monotone thresholds of the chain.)
pub fn switch_points(c: &Chain, max_steps: u32, lo: f64, hi: f64, scan: usize) -> Vec<SwitchPoint> {
    let pol = |b: f64| backward(c, max_steps, b).0.pop().expect("n >= 2");
    let mut out = Vec::new();
    let mut a = lo;
    let mut pa = pol(a);
    for i in 1..=scan.max(1) {
        let b = lo + (hi - lo) * i as f64 / scan.max(1) as f64;
        let pb = pol(b);
        if pb != pa {
            let (mut l, mut h) = (a, b);
            while h - l > 1e-9 {
                let m = 0.5 * (l + h);
                if pol(m) == pa {
                    l = m;
                } else {
                    h = m;
                }
            }
            out.push(SwitchPoint {
                beta: 0.5 * (l + h),
                before: pa.clone(),
                after: pol(h),
            });
        }
        a = b;
        pa = pb;
    }
    out
}

/// `RRRRRWWWWW`: the actions of positions 0 … n − 1.
pub fn policy_string(run: &[bool]) -> String {
    run.iter().map(|&r| if r { 'R' } else { 'W' }).collect()
}
