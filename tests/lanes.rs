//! The per-lane-clock trainer (`train_pack` with N = 1: a lane does its M-step as soon as
//! its own episode ends and starts its next one while the others keep stepping) must give
//! the bits of the lockstep trainer (every lane waits for the pack's longest episode):
//! same episode lengths, same final parameters, same status and step counts, over the
//! settings that take different code paths (hidden width 16 and otherwise, K = 1 and
//! K > 1, SGD and Adam, normalisation, baselines, mean reduction, trajectory weighting,
//! full and partial packs, a diverging agent).

use rsem::config::{Baseline, Reduce, RunConfig, Status, Weighting};
use rsem::em::{train_pack, train_pack_lockstep, Agent, TrainOutcome, LANES};
use rsem::optim::{OptimizerKind, Schedule};

fn bits(o: &TrainOutcome) -> (Vec<u32>, Vec<u64>, String, u64) {
    (
        o.lengths.clone(),
        o.params.iter().map(|p| p.to_bits()).collect(),
        format!("{:?}", o.status),
        o.env_steps,
    )
}

fn agents(n: usize) -> Vec<Agent> {
    (0..n as u64)
        .map(|i| Agent {
            seed: 100 + i / 3,
            beta: [-0.01, 0.0, 0.02][(i % 3) as usize],
        })
        .collect()
}

fn check<const L: usize>(cfg: &RunConfig, agents: &[Agent]) {
    let new = train_pack::<L>(cfg, agents);
    let old = train_pack_lockstep::<L>(cfg, agents);
    assert_eq!(new.len(), old.len());
    for (i, (a, b)) in new.iter().zip(&old).enumerate() {
        assert_eq!(bits(a), bits(b), "agent {i}, cfg {cfg:?}");
    }
}

#[test]
fn per_lane_clocks_equal_lockstep_paper_protocol() {
    let cfg = RunConfig {
        train_episodes: 300,
        ..RunConfig::default()
    };
    check::<LANES>(&cfg, &agents(16));
    check::<LANES>(&cfg, &agents(5));
    check::<1>(&cfg, &agents(1));
}

#[test]
fn per_lane_clocks_equal_lockstep_variants() {
    let base = RunConfig {
        train_episodes: 60,
        ..RunConfig::default()
    };
    let variants = [
        RunConfig {
            m_steps: 3,
            ..base.clone()
        },
        RunConfig {
            hidden: 8,
            ..base.clone()
        },
        RunConfig {
            hidden: 20,
            m_steps: 2,
            ..base.clone()
        },
        RunConfig {
            optimizer: OptimizerKind::Sgd,
            normalize: false,
            lr: 1e-4,
            ..base.clone()
        },
        RunConfig {
            normalize: true,
            baseline: Baseline::Standardize,
            reduce: Reduce::Mean,
            m_steps: 2,
            ..base.clone()
        },
        RunConfig {
            baseline: Baseline::BatchMean,
            weighting: Weighting::Trajectory,
            ..base.clone()
        },
    ];
    for cfg in &variants {
        check::<LANES>(cfg, &agents(16));
        check::<4>(cfg, &agents(3));
    }
}

#[test]
fn per_lane_clocks_equal_lockstep_when_an_agent_diverges() {
    // Raw e^{5R} weights and an absurd SGD step (as in tests/em.rs's divergence guard):
    // the agent is marked diverged at the same episode on both paths.
    let cfg = RunConfig {
        train_episodes: 40,
        normalize: false,
        optimizer: OptimizerKind::Sgd,
        schedule: Schedule::Constant,
        lr: 1e30,
        ..RunConfig::default()
    };
    let mut a = agents(6);
    a[2].beta = 5.0;
    check::<LANES>(&cfg, &a);
    let outs = train_pack::<LANES>(&cfg, &a);
    assert_eq!(outs[2].status, Status::Diverged);
    assert!(!outs[2].lengths.is_empty() && outs[2].lengths.len() < 40);
}
