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
    /// Length (= return) of every training episode recorded.
    pub train_lengths: Vec<u32>,
    /// Test episode lengths (= returns) per test model; empty if the run diverged.
    pub test_lengths: Vec<Vec<u32>>,
    pub train_env_steps: u64,
    pub test_env_steps: u64,
    /// Wall time of the run's pack divided among its agents.
    pub wall_s: f64,
}
