//! One run's resolved configuration, with the paper's protocol as the default.
//!
//! Every hyperparameter of a run is a field of [`RunConfig`]; [`RunConfig::default`] is
//! the paper's setting (Sec. VI): 200-step cart-pole, MLP with 16 hidden units, Adam with
//! α = 0.01 and a decaying step size, γ = 0.99, one episode and one gradient step per
//! iteration (update (8)), 1000 training episodes, 500 sampled test runs, nominal model.
//! Parsing and validation of user input live in [`crate::grid`]; past it, a `RunConfig`
//! is trusted.

use crate::cartpole::Physics;
use crate::env::EnvKind;
use crate::optim::{OptimizerKind, Schedule, ScheduleUnit};
use crate::risky_chain::Chain;
use serde::{Deserialize, Serialize};

/// Upper bounds on the sizes a run allocates and loops over (README, "Grid reference"):
/// far above any study's needs, low enough that a typo is refused before it runs.
pub const MAX_HIDDEN: u32 = 4096;
pub const MAX_STEPS: u32 = 100_000;
pub const MAX_TRAIN_EPISODES: u32 = 10_000_000;
pub const MAX_TEST_EPISODES: u32 = 1_000_000;
pub const MAX_M_STEPS: u32 = 10_000;
/// Steps one E-step can hold (episodes_per_iter × max_steps), the trainer's batch memory.
pub const MAX_BATCH_STEPS: u64 = 10_000_000;

/// Which return weights each step in the E-step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Weighting {
    /// w_t = e^{βR_t} with R_t the discounted reward-to-go (eq. 8).
    RewardToGo,
    /// w_t = e^{βR} with R the episode's whole discounted return (eq. 9).
    Trajectory,
}

/// How the M-step reduces over a batch's steps.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reduce {
    /// Σ_t (as the paper writes it).
    Sum,
    /// Mean over the batch's steps (the authors' public code).
    Mean,
}

/// Variance reduction applied to the weights after they are computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Baseline {
    /// Raw weights (fidelity to the paper).
    None,
    /// w − mean(w) over the batch's steps.
    BatchMean,
    /// (w − mean(w)) / (std(w) + ε) over the batch's steps (PyTorch's REINFORCE example).
    Standardize,
    /// w_t − V_φ(s_t): a learned state-value baseline ([`crate::critic`]).
    Critic,
}

/// Status of a finished run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    Ok,
    /// A parameter, weight or gradient became non-finite; training stopped there.
    Diverged,
}

impl Status {
    pub fn as_str(&self) -> &'static str {
        match self {
            Status::Ok => "ok",
            Status::Diverged => "diverged",
        }
    }
}

/// Everything that determines one run. Deterministic: same config ⇒ same record.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Seed of every random stream of the run (policy init, training, test).
    pub seed: u64,
    /// Risk parameter β of J_β = E[β e^{βR}] (eq. 5); 0 is REINFORCE.
    pub beta: f64,
    /// Episode truncation (200 in the paper; 500 is CartPole-v1).
    pub max_steps: u32,
    /// Hidden units H of the MLP.
    pub hidden: u32,
    /// Discount γ of the reward-to-go.
    pub gamma: f64,
    pub optimizer: OptimizerKind,
    /// Initial step size α.
    pub lr: f64,
    pub schedule: Schedule,
    /// The schedule's a (inverse) or per-step factor (exponential). The default
    /// `inverse` with a = 0.001 is ours, not the paper's or the authors' (see [`crate::optim`]).
    pub lr_decay: f64,
    /// What the schedule's k and Adam's bias correction count (see [`crate::optim`]).
    pub schedule_unit: ScheduleUnit,
    pub adam_beta1: f64,
    pub adam_beta2: f64,
    pub adam_eps: f64,
    /// N: episodes sampled per E-step.
    pub episodes_per_iter: u32,
    /// K: gradient steps per M-step on the fixed sample.
    pub m_steps: u32,
    /// Training episodes in total (episodes_per_iter divides it).
    pub train_episodes: u32,
    pub weighting: Weighting,
    /// Compute e^{βR} in log space relative to the batch's log-mean-exp.
    pub normalize: bool,
    pub reduce: Reduce,
    pub baseline: Baseline,
    // The critic keys are left out of the serialised form at their defaults, so the
    // resolved grid (`DIR/grid.yaml`) of a run that does not use them is what it was before
    // they existed, and such datasets still resume.
    /// H_c: hidden units of the critic V_φ (`baseline: critic` only).
    #[serde(skip_serializing_if = "is_default_critic_hidden")]
    pub critic_hidden: u32,
    /// The critic's step size; `None` (key absent) means the run's `lr`
    /// ([`RunConfig::effective_critic_lr`]). `baseline: critic` only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub critic_lr: Option<f64>,
    /// Critic optimiser steps per EM iteration (`baseline: critic` only).
    #[serde(skip_serializing_if = "is_default_critic_steps")]
    pub critic_steps: u32,
    /// Physical model used for training.
    pub train_model: Physics,
    /// Test episodes per test model.
    pub test_episodes: u32,
    /// Greedy (arg-max) test actions instead of sampled ones.
    pub test_greedy: bool,
    /// Models each trained agent is tested under (never re-trained per model).
    pub test_models: Vec<Physics>,
    /// Environment (key `env`). Left out of the serialised config while default, so the
    /// resolved grids and pack keys of cart-pole datasets are what they were.
    #[serde(skip_serializing_if = "is_default")]
    pub env: EnvKind,
    /// risky_chain's keys `chain_length`, `fall_prob`, `fall_penalty` (same rule).
    #[serde(skip_serializing_if = "is_default")]
    pub chain: Chain,
}

fn is_default<T: Default + PartialEq>(v: &T) -> bool {
    *v == T::default()
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig {
            seed: 0,
            beta: 0.0,
            max_steps: 200,
            hidden: 16,
            gamma: 0.99,
            optimizer: OptimizerKind::Adam,
            lr: 0.01,
            schedule: Schedule::Inverse,
            lr_decay: 0.001,
            schedule_unit: ScheduleUnit::Iteration,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-8,
            episodes_per_iter: 1,
            m_steps: 1,
            train_episodes: 1000,
            weighting: Weighting::RewardToGo,
            normalize: false,
            reduce: Reduce::Sum,
            baseline: Baseline::None,
            critic_hidden: 16,
            critic_lr: None,
            critic_steps: 1,
            train_model: Physics::default(),
            test_episodes: 500,
            test_greedy: false,
            test_models: vec![Physics::default()],
            env: EnvKind::Cartpole,
            chain: Chain::default(),
        }
    }
}

fn is_default_critic_hidden(v: &u32) -> bool {
    *v == RunConfig::default().critic_hidden
}

fn is_default_critic_steps(v: &u32) -> bool {
    *v == RunConfig::default().critic_steps
}

impl RunConfig {
    /// Iterations of EM (E-step + M-step) in a run.
    pub fn iterations(&self) -> u32 {
        self.train_episodes / self.episodes_per_iter
    }

    /// The critic's step size: `critic_lr`, or `lr` when it is not given.
    pub fn effective_critic_lr(&self) -> f64 {
        self.critic_lr.unwrap_or(self.lr)
    }

    /// The worst return one test episode of this run can have (its environment's bound),
    /// which scores a diverged run as the worst outcome in reports: 0 on cart-pole (+1 per
    /// step), [`Chain::worst_return`] on risky_chain.
    pub fn worst_return(&self) -> f64 {
        match self.env {
            EnvKind::Cartpole => 0.0,
            EnvKind::RiskyChain => self.chain.worst_return(self.max_steps),
        }
    }

    /// Runs whose configs differ only in `seed` and `beta` can share a SIMD pack: every
    /// structural quantity (array sizes, loop counts, schedules) is then the same.
    pub fn pack_key(&self) -> String {
        let mut c = self.clone();
        c.seed = 0;
        c.beta = 0.0;
        serde_json::to_string(&c).expect("config serialises")
    }

    /// Semantic checks; [`crate::grid`] reports these with file positions.
    pub fn check(&self) -> Result<(), String> {
        let c = self;
        let fin = |k: &str, v: f64| -> Result<(), String> {
            if v.is_finite() {
                Ok(())
            } else {
                Err(format!("{k} must be finite, got {v}"))
            }
        };
        fin("beta", c.beta)?;
        let within = |k: &str, v: u32, max: u32| -> Result<(), String> {
            if (1..=max).contains(&v) {
                Ok(())
            } else {
                Err(format!("{k} must be in 1 ..= {max}, got {v}"))
            }
        };
        within("max_steps", c.max_steps, MAX_STEPS)?;
        within("hidden", c.hidden, MAX_HIDDEN)?;
        if !(c.gamma > 0.0 && c.gamma <= 1.0) {
            return Err(format!("gamma must be in (0, 1], got {}", c.gamma));
        }
        if !(c.lr.is_finite() && c.lr > 0.0) {
            return Err(format!("lr must be finite and > 0, got {}", c.lr));
        }
        if !(c.lr_decay.is_finite() && c.lr_decay >= 0.0) {
            return Err(format!(
                "lr_decay must be finite and >= 0, got {}",
                c.lr_decay
            ));
        }
        if c.schedule == Schedule::Exponential && !(c.lr_decay > 0.0 && c.lr_decay <= 1.0) {
            return Err(format!(
                "lr_decay must be in (0, 1] for schedule: exponential, got {}",
                c.lr_decay
            ));
        }
        for (k, v) in [("adam_beta1", c.adam_beta1), ("adam_beta2", c.adam_beta2)] {
            if !(0.0..1.0).contains(&v) {
                return Err(format!("{k} must be in [0, 1), got {v}"));
            }
        }
        if !(c.adam_eps.is_finite() && c.adam_eps > 0.0) {
            return Err(format!(
                "adam_eps must be finite and > 0, got {}",
                c.adam_eps
            ));
        }
        if c.episodes_per_iter == 0 {
            return Err("episodes_per_iter (N) must be at least 1, got 0".into());
        }
        within("m_steps (K)", c.m_steps, MAX_M_STEPS)?;
        within("train_episodes", c.train_episodes, MAX_TRAIN_EPISODES)?;
        if c.episodes_per_iter as u64 * c.max_steps as u64 > MAX_BATCH_STEPS {
            return Err(format!(
                "episodes_per_iter ({}) × max_steps ({}) must be at most {MAX_BATCH_STEPS} \
                 (the steps one E-step holds)",
                c.episodes_per_iter, c.max_steps
            ));
        }
        if !c.train_episodes.is_multiple_of(c.episodes_per_iter) {
            return Err(format!(
                "train_episodes ({}) must be a multiple of episodes_per_iter ({})",
                c.train_episodes, c.episodes_per_iter
            ));
        }
        // Issue 9 item 5: with one episode per iteration, eq. 9 gives every step of the
        // batch the same weight, and a batch baseline then removes it (w − mean(w) is 0 up
        // to rounding): nothing would be learned and β would have no effect.
        if c.weighting == Weighting::Trajectory
            && c.episodes_per_iter == 1
            && matches!(c.baseline, Baseline::BatchMean | Baseline::Standardize)
        {
            return Err(format!(
                "baseline: {} with weighting: trajectory and episodes_per_iter: 1 cannot learn: \
                 every step of the batch has the same weight e^{{βR}}, which the baseline \
                 subtracts (use episodes_per_iter > 1, reward_to_go, or baseline: none)",
                enum_name(&c.baseline)
            ));
        }
        if !(1..=crate::critic::MAX_HIDDEN).contains(&c.critic_hidden) {
            return Err(format!(
                "critic_hidden must be in 1..={}, got {}",
                crate::critic::MAX_HIDDEN,
                c.critic_hidden
            ));
        }
        if let Some(v) = c.critic_lr {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("critic_lr must be finite and > 0, got {v}"));
            }
        }
        if !(1..=crate::critic::MAX_STEPS).contains(&c.critic_steps) {
            return Err(format!(
                "critic_steps must be in 1..={}, got {}",
                crate::critic::MAX_STEPS,
                c.critic_steps
            ));
        }
        within("test_episodes", c.test_episodes, MAX_TEST_EPISODES)?;
        check_physics("train_model", &c.train_model)?;
        if c.test_models.is_empty() {
            return Err("test models must not be empty".into());
        }
        for (i, m) in c.test_models.iter().enumerate() {
            check_physics(&format!("test models[{i}]"), m)?;
        }
        c.chain.check()?;
        check_env_keys(c)
    }
}

/// Each environment's keys only with that environment: chain keys (unless at their
/// defaults) need `env: risky_chain`, cart-pole physics keys and test models need
/// `env: cartpole`. Messages start with the offending key, which [`crate::grid`] locates.
fn check_env_keys(c: &RunConfig) -> Result<(), String> {
    match c.env {
        EnvKind::Cartpole => {
            let (d, ch) = (Chain::default(), c.chain);
            let bad = if ch.chain_length != d.chain_length {
                Some(("chain_length", ch.chain_length as f64))
            } else if ch.fall_prob != d.fall_prob {
                Some(("fall_prob", ch.fall_prob))
            } else if ch.fall_penalty != d.fall_penalty {
                Some(("fall_penalty", ch.fall_penalty))
            } else {
                None
            };
            match bad {
                Some((k, v)) => Err(format!(
                    "key `{k}`: invalid value {v}: a risky_chain key, but this run has env: cartpole (set env: risky_chain)"
                )),
                None => Ok(()),
            }
        }
        EnvKind::RiskyChain => {
            if c.normalize {
                // 2^{-j} is set from cart-pole's largest return; the chain's returns are
                // ≤ 0, so e^{βR} ≤ 1 for β > 0 already and there is nothing to rescale.
                return Err("key `normalize`: invalid value true: normalize is cart-pole's rescale by its largest return; risky_chain's returns are <= 0 (e^{βR} <= 1 for β > 0), so it needs normalize: false".into());
            }
            let (d, m) = (Physics::default(), c.train_model);
            for (k, v, dv) in [
                ("length", m.length, d.length),
                ("masspole", m.masspole, d.masspole),
                ("masscart", m.masscart, d.masscart),
                ("force_mag", m.force_mag, d.force_mag),
            ] {
                if v != dv {
                    return Err(format!(
                        "key `{k}`: invalid value {v}: a cart-pole physics key, but this run has env: risky_chain"
                    ));
                }
            }
            if c.test_models != vec![d] {
                return Err(
                    "key `models`: test models are cart-pole physics, but this run has env: risky_chain"
                        .into(),
                );
            }
            Ok(())
        }
    }
}

fn enum_name<E: Serialize>(e: &E) -> String {
    serde_json::to_value(e)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default()
}

/// Physical parameters must be finite and positive.
pub fn check_physics(key: &str, p: &Physics) -> Result<(), String> {
    for (k, v) in [
        ("gravity", p.gravity),
        ("masscart", p.masscart),
        ("masspole", p.masspole),
        ("length", p.length),
        ("force_mag", p.force_mag),
        ("tau", p.tau),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(format!("{key}.{k} must be finite and > 0, got {v}"));
        }
    }
    Ok(())
}
