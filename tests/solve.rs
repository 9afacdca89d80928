//! The exact solver of risky_chain: a 2-position instance by hand, the β → 0 limit, and its
//! return distribution against Monte-Carlo episodes of the SoA environment.
// Lane loops index several SoA arrays by the same lane number.
#![allow(clippy::needless_range_loop)]

use rsem::env::Env;
use rsem::real::Real;
use rsem::risky_chain::{Chain, RiskyChain};
use rsem::rng::{stream, Purpose, Stream};
use rsem::solve::solve;

#[test]
fn two_position_chain_solved_by_hand() {
    // n = 2, p = 0.25, F = 3. Position 1: walk = −1; run = CE of {−1 w.p. .75, −3 w.p. .25}.
    // Position 0: walk = −1 + W(1) = −2; run = same lottery (a run from 0 reaches 2).
    let c = Chain {
        chain_length: 2,
        fall_prob: 0.25,
        fall_penalty: 3.0,
    };
    let ce = |b: f64| {
        if b == 0.0 {
            -0.75 + 0.25 * -3.0 // −1.5
        } else {
            (0.75 * (-b).exp() + 0.25 * (-3.0 * b).exp()).ln() / b
        }
    };
    // β = 0: run at 0 (−1.5 > −2), walk at 1 (−1 > −1.5); R ∈ {−3: .25, −1: .75}.
    let s = solve(&c, 200, 0.0, 0.05);
    assert_eq!(s.run, vec![true, false]);
    assert_eq!(s.dist, vec![(-3.0, 0.25), (-1.0, 0.75)]);
    assert_eq!(s.mean, -1.5);
    assert_eq!(s.quantile, -3.0); // P(R ≤ −3) = .25 > .05
    assert_eq!(s.ce, -1.5);
    assert_eq!(s.value, vec![-1.5, -1.0]);
    // β = 1: CE_run = log(.75e^{−1} + .25e^{−3}) = −1.2436 > −2 at 0, < −1 at 1.
    let s = solve(&c, 200, 1.0, 0.05);
    assert!((ce(1.0) - -1.2436).abs() < 1e-4);
    assert_eq!(s.run, vec![true, false]);
    assert!((s.ce - ce(1.0)).abs() < 1e-12);
    // β = −1: CE_run = −log(.75e + .25e³) = −1.9544 > −2: still runs at 0.
    let s = solve(&c, 200, -1.0, 0.05);
    assert!((ce(-1.0) - -1.9544).abs() < 1e-4);
    assert_eq!(s.run, vec![true, false]);
    // β = −2: CE_run = −½·log(.75e² + .25e⁶) = −2.3336 < −2: walks everywhere, R = −2 surely.
    let s = solve(&c, 200, -2.0, 0.05);
    assert!((ce(-2.0) - -2.3336).abs() < 1e-4);
    assert_eq!(s.run, vec![false, false]);
    assert_eq!(s.dist, vec![(-2.0, 1.0)]);
    assert!((s.ce - -2.0).abs() < 1e-12);
    assert_eq!(s.quantile, -2.0);
    // Truncation: with max_steps = 1 from position 0, walking ends at −1 (truncated) and
    // running at −1 or −3; risk-neutral walks (−1 > −1.5).
    let s = solve(&c, 1, 0.0, 0.05);
    assert!(!s.run[0]);
    assert_eq!(s.dist, vec![(-1.0, 1.0)]);
}

#[test]
fn beta_to_zero_agrees_with_the_expected_return_solution() {
    for c in [
        Chain::default(),
        Chain {
            chain_length: 25,
            fall_prob: 0.05,
            fall_penalty: 40.3,
        },
    ] {
        let s0 = solve(&c, 200, 0.0, 0.05);
        assert_eq!(s0.ce, s0.mean);
        for b in [1e-6, -1e-6] {
            let s = solve(&c, 200, b, 0.05);
            assert_eq!(s.run, s0.run, "beta {b}");
            assert_eq!(s.dist, s0.dist);
            // CE_β = mean + β·Var/2 + O(β²): within 1e-4 of the mean at |β| = 1e-6.
            assert!(
                (s.ce - s0.mean).abs() < 1e-4,
                "beta {b}: {} vs {}",
                s.ce,
                s0.mean
            );
        }
    }
}

#[test]
fn ce_of_the_distribution_is_the_value_at_the_start_and_the_policy_moves_with_beta() {
    let c = Chain::default();
    let mut runs_prev = 0;
    for b in [-0.3, -0.1, -0.03, 0.0, 0.03, 0.1, 0.3] {
        let s = solve(&c, 200, b, 0.05);
        assert!(
            (s.ce - s.value[0]).abs() < 1e-9 * (1.0 + s.ce.abs()),
            "beta {b}"
        );
        assert!(s.stationary);
        assert!((s.dist.iter().map(|d| d.1).sum::<f64>() - 1.0).abs() < 1e-12);
        let runs = s.run.iter().filter(|&&r| r).count();
        assert!(
            runs >= runs_prev,
            "risk seeking runs at least as much: beta {b}"
        );
        runs_prev = runs;
    }
    // The documented defaults: all walk at β = −0.3, run at 0..4 at β = 0, at 0..8 at 0.3.
    assert_eq!(solve(&c, 200, -0.3, 0.05).run, vec![false; 10]);
    let r0: Vec<bool> = (0..10).map(|k| k < 5).collect();
    assert_eq!(solve(&c, 200, 0.0, 0.05).run, r0);
    let r3: Vec<bool> = (0..10).map(|k| k < 9).collect();
    assert_eq!(solve(&c, 200, 0.3, 0.05).run, r3);
}

/// Returns of `episodes` episodes of the SoA chain (16 lanes, f32) under the solution's
/// stationary policy.
fn monte_carlo(c: &Chain, run: &[bool], episodes: usize) -> Vec<f64> {
    const L: usize = 16;
    let mut out = Vec::with_capacity(episodes);
    let mut reward = [0.0; L];
    for batch in 0..episodes / L {
        let mut env = <RiskyChain<f32, L> as Env<f32, L>>::new(c);
        let mut rngs: [Stream; L] = std::array::from_fn(|_| stream(7, Purpose::Train, 0));
        for (l, rng) in rngs.iter_mut().enumerate() {
            env.reset_lane(l, rng, 7, (batch * L + l) as u64);
        }
        let mut ret = [0.0f64; L];
        while env.any_alive() {
            let right: [bool; L] =
                std::array::from_fn(|l| run[(env.pos[l].to_f64() as usize).min(run.len() - 1)]);
            env.step(&right, 200, &mut reward);
            for l in 0..L {
                ret[l] += reward[l];
            }
        }
        out.extend_from_slice(&ret);
    }
    out
}

#[test]
fn exact_distribution_matches_monte_carlo_of_the_soa_environment() {
    // 200 000 episodes; each support point's frequency within 5 binomial standard errors
    // (5·sqrt(p(1−p)/N)) of the exact probability, and no return outside the support.
    let c = Chain::default();
    let n = 200_000;
    for b in [-0.1, 0.0, 0.1] {
        let s = solve(&c, 200, b, 0.05);
        let mc = monte_carlo(&c, &s.run, n);
        assert_eq!(mc.len(), n);
        for &r in &mc {
            assert!(
                s.dist.iter().any(|d| d.0 == r),
                "return {r} not in the support"
            );
        }
        for &(r, p) in &s.dist {
            let f = mc.iter().filter(|&&x| x == r).count() as f64 / n as f64;
            let se = (p * (1.0 - p) / n as f64).sqrt();
            assert!(
                (f - p).abs() <= 5.0 * se + 1e-12,
                "beta {b} return {r}: {f} vs {p}"
            );
        }
        let mean = mc.iter().sum::<f64>() / n as f64;
        let var: f64 = s.dist.iter().map(|&(r, p)| p * (r - s.mean).powi(2)).sum();
        assert!(
            (mean - s.mean).abs() <= 5.0 * (var / n as f64).sqrt(),
            "beta {b}"
        );
    }
}

/// CE_β of a lottery tends to its mean as β → 0 from either side, with the series
/// μ + β·σ²/2 + β²·κ₃/6 + …: here μ = −1.5, σ² = 0.75, κ₃ = −0.75.
#[test]
fn certainty_equivalent_is_continuous_at_beta_zero() {
    use rsem::solve::certainty_equivalent;
    let lottery = [(0.25, -3.0), (0.75, -1.0)];
    assert_eq!(certainty_equivalent(&lottery, 0.0), -1.5);
    let mut b = 1e-3;
    while b > 1e-300 {
        for beta in [b, -b] {
            let ce = certainty_equivalent(&lottery, beta);
            let series = -1.5 + beta * 0.75 / 2.0;
            assert!(
                (ce - series).abs() <= beta * beta + 4.0 * f64::EPSILON,
                "β {beta}: {ce} vs {series}"
            );
        }
        b /= 7.0;
    }
    // Far from 0, the log-sum-exp form: the closed form, and no overflow at |β|·v ≈ 1e4.
    for beta in [-1.0f64, -0.7, 0.7, 3.0] {
        let direct = (0.25 * (-3.0 * beta).exp() + 0.75 * (-beta).exp()).ln() / beta;
        let ce = certainty_equivalent(&lottery, beta);
        assert!((ce - direct).abs() < 1e-14, "β {beta}: {ce} vs {direct}");
    }
    let far = [(0.5, -10000.0), (0.5, 0.0)];
    assert!((certainty_equivalent(&far, 1.0) + 2f64.ln()).abs() < 1e-9);
    assert!((certainty_equivalent(&far, -1.0) - (-10000.0 + 2f64.ln())).abs() < 1e-9);
}
