//! Learning under the paper protocol (1000 training episodes, 8 seeds per setting).
//!
//! Asserted: β = 0 with raw weights, and β = ±0.01 with `baseline: standardize`, each reach
//! an average (over seeds) of the mean training return of the last 100 episodes ≥ 120 (a
//! random policy gets ~22). Reported without asserting: raw-weight β = ±0.01. The same bar
//! for `baseline: critic` (default critic: H_c = 16, critic_lr = lr, one critic step per
//! iteration) at β = 0 and β = ±0.01.

use rsem::config::{Baseline, RunConfig, Status};
use rsem::simd::Isa;
use rsem::train::{train_agents, Agent, LANES};

fn last100_mean_over_seeds(
    cfg: &RunConfig,
    beta: f64,
    seeds: std::ops::Range<u64>,
) -> (f64, Vec<f64>) {
    let agents: Vec<Agent> = seeds.map(|seed| Agent { seed, beta }).collect();
    let outs = train_agents::<LANES>(cfg, &agents, Isa::selected());
    let per: Vec<f64> = outs
        .iter()
        .map(|o| {
            assert_eq!(o.status, Status::Ok);
            let tail = &o.lengths[o.lengths.len() - 100..];
            tail.iter().map(|&v| v as f64).sum::<f64>() / 100.0
        })
        .collect();
    (per.iter().sum::<f64>() / per.len() as f64, per)
}

#[test]
fn paper_protocol_learns() {
    let raw = RunConfig::default();
    let std = RunConfig {
        baseline: Baseline::Standardize,
        ..RunConfig::default()
    };
    let (m0, p0) = last100_mean_over_seeds(&raw, 0.0, 0..8);
    let (mn, pn) = last100_mean_over_seeds(&std, -0.01, 0..8);
    let (mp, pp) = last100_mean_over_seeds(&std, 0.01, 0..8);
    let (rn, prn) = last100_mean_over_seeds(&raw, -0.01, 0..8);
    let (rp, prp) = last100_mean_over_seeds(&raw, 0.01, 0..8);
    eprintln!("last-100 mean training return, 8 seeds:");
    eprintln!("  beta=0     raw          {m0:6.1}  {p0:.0?}");
    eprintln!("  beta=-0.01 standardize  {mn:6.1}  {pn:.0?}");
    eprintln!("  beta=+0.01 standardize  {mp:6.1}  {pp:.0?}");
    eprintln!("  beta=-0.01 raw (report) {rn:6.1}  {prn:.0?}");
    eprintln!("  beta=+0.01 raw (report) {rp:6.1}  {prp:.0?}");
    assert!(m0 >= 120.0, "REINFORCE (raw) learned only {m0}");
    assert!(mn >= 120.0, "beta=-0.01 standardize learned only {mn}");
    assert!(mp >= 120.0, "beta=+0.01 standardize learned only {mp}");
}

#[test]
fn paper_protocol_learns_with_critic_baseline() {
    let cfg = RunConfig {
        baseline: Baseline::Critic,
        ..RunConfig::default()
    };
    let (m0, p0) = last100_mean_over_seeds(&cfg, 0.0, 0..8);
    let (mn, pn) = last100_mean_over_seeds(&cfg, -0.01, 0..8);
    let (mp, pp) = last100_mean_over_seeds(&cfg, 0.01, 0..8);
    eprintln!("last-100 mean training return, 8 seeds, baseline: critic:");
    eprintln!("  beta=0      {m0:6.1}  {p0:.0?}");
    eprintln!("  beta=-0.01  {mn:6.1}  {pn:.0?}");
    eprintln!("  beta=+0.01  {mp:6.1}  {pp:.0?}");
    assert!(m0 >= 120.0, "beta=0 critic learned only {m0}");
    assert!(mn >= 120.0, "beta=-0.01 critic learned only {mn}");
    assert!(mp >= 120.0, "beta=+0.01 critic learned only {mp}");
}
