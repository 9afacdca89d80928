//! What a finished run hands to the store: its identity, configuration and outcomes.

use crate::config::{RunConfig, Status};
use crate::grid::Value;

/// One run's results. Everything except `wall_s` is a deterministic function of the
/// run's configuration.
#[derive(Clone, Debug, PartialEq)]
pub struct RunRecord {
    pub run_id: u64,
    /// Values of the grid's axes, aligned with `Grid::axis_names()` (β and seed are taken
    /// from `config`).
    pub axis_values: Vec<Value>,
    pub config: RunConfig,
    pub status: Status,
    /// Length (steps) of every training episode recorded.
    pub train_lengths: Vec<u32>,
    /// Undiscounted return of the same episodes (= length on cart-pole).
    pub train_returns: Vec<f64>,
    /// Test episode lengths per test model; empty if the run diverged.
    pub test_lengths: Vec<Vec<u32>>,
    /// Test episode returns per test model, aligned with `test_lengths`.
    pub test_returns: Vec<Vec<f64>>,
    /// The trained policy's π(action 1 | state) for every state of an environment with a
    /// small state set (risky_chain: positions 0 … n−1); empty for cart-pole and for
    /// diverged runs.
    pub policy: Vec<f64>,
    pub train_env_steps: u64,
    pub test_env_steps: u64,
    /// Wall time of the run's pack divided among its agents.
    pub wall_s: f64,
}
