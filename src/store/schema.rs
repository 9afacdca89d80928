//! Arrow schemas of the dataset's three tables and conversion of records into batches.
//!
//! Axis columns are typed from the grid's key kinds (β Float64, seed UInt64, integer keys
//! UInt32, booleans Boolean, enum keys Utf8) so pandas, polars and DuckDB read β as a
//! number and merge it across files. The golden file `tests/golden/schema.txt` pins these.
//! `test_returns` has a `model_convention` column only in a grid with a `length_only`
//! test model (see [`crate::cartpole::Convention`]).

use crate::grid::{Grid, Kind, Value};
use crate::record::RunRecord;
use arrow_array::builder::{BooleanBuilder, StringBuilder};
use arrow_array::{ArrayRef, Float64Array, RecordBatch, UInt32Array, UInt64Array};
use arrow_schema::{DataType, Field, Schema, SchemaRef};
use std::sync::Arc;

fn axis_type(name: &str, kind: Option<Kind>) -> DataType {
    if name == "seed" {
        return DataType::UInt64;
    }
    match kind.expect("axis has a kind") {
        Kind::F64 => DataType::Float64,
        Kind::U32 => DataType::UInt32,
        Kind::Bool => DataType::Boolean,
        Kind::Enum(_) => DataType::Utf8,
    }
}

fn axis_fields(grid: &Grid) -> Vec<Field> {
    grid.axis_names()
        .iter()
        .zip(grid.axis_kinds())
        .map(|(n, k)| Field::new(n, axis_type(n, k), false))
        .collect()
}

/// `test_returns`: one row per test episode.
pub fn test_returns_schema(grid: &Grid) -> SchemaRef {
    let mut f = vec![Field::new("run_id", DataType::UInt64, false)];
    f.extend(axis_fields(grid));
    f.extend([
        Field::new("model", DataType::UInt32, false),
        Field::new("model_length", DataType::Float64, false),
        Field::new("model_masspole", DataType::Float64, false),
        Field::new("model_masscart", DataType::Float64, false),
        Field::new("model_force_mag", DataType::Float64, false),
    ]);
    if has_convention(grid) {
        f.push(Field::new("model_convention", DataType::Utf8, false));
    }
    f.extend([
        Field::new("test_episode", DataType::UInt32, false),
        Field::new("return", DataType::Float64, false),
        Field::new("length", DataType::UInt32, false),
    ]);
    Arc::new(Schema::new(f))
}

/// `model_convention` is a column only when a test model uses a non-default convention,
/// so datasets without one keep their bytes (and old datasets their schema).
fn has_convention(grid: &Grid) -> bool {
    grid.base
        .test_models
        .iter()
        .any(|m| !m.convention.is_consistent())
}

/// `train_curves`: one row per training episode.
pub fn train_curves_schema(grid: &Grid) -> SchemaRef {
    let mut f = vec![Field::new("run_id", DataType::UInt64, false)];
    f.extend(axis_fields(grid));
    f.extend([
        Field::new("episode", DataType::UInt32, false),
        Field::new("return", DataType::Float64, false),
        Field::new("length", DataType::UInt32, false),
    ]);
    Arc::new(Schema::new(f))
}

/// `policy`: one row per (run, state) of an environment with a small state set
/// (risky_chain: positions 0 … n−1): the trained policy's probability of action 1 (*run*)
/// there. Diverged runs have no rows.
pub fn policy_schema(grid: &Grid) -> SchemaRef {
    let mut f = vec![Field::new("run_id", DataType::UInt64, false)];
    f.extend(axis_fields(grid));
    f.extend([
        Field::new("state", DataType::UInt32, false),
        Field::new("p_action", DataType::Float64, false),
    ]);
    Arc::new(Schema::new(f))
}

/// Rows of `policy` for these records (`None` when none of them has a policy, e.g. a
/// cart-pole grid: the table is then not written).
pub fn policy_batch(grid: &Grid, recs: &[RunRecord]) -> Option<RecordBatch> {
    if recs.iter().all(|r| r.policy.is_empty()) {
        return None;
    }
    let rows = recs.iter().map(|r| r.policy.len()).sum();
    let mut run_id = Vec::with_capacity(rows);
    let mut axes = AxisCols::new(grid, rows);
    let (mut state, mut p) = (Vec::with_capacity(rows), Vec::with_capacity(rows));
    for r in recs {
        let n = r.policy.len();
        repeat(&mut run_id, r.run_id, n);
        axes.append(r, n);
        state.extend(0..n as u32);
        p.extend_from_slice(&r.policy);
    }
    let mut cols: Vec<ArrayRef> = vec![Arc::new(UInt64Array::from(run_id))];
    cols.extend(axes.finish());
    cols.extend([
        Arc::new(UInt32Array::from(state)) as ArrayRef,
        Arc::new(Float64Array::from(p)),
    ]);
    Some(RecordBatch::try_new(policy_schema(grid), cols).expect("schema matches"))
}

/// `runs`: one row per run, every resolved hyperparameter.
pub fn runs_schema() -> SchemaRef {
    use DataType::*;
    let f = |n: &str, t: DataType| Field::new(n, t, false);
    Arc::new(Schema::new(vec![
        f("run_id", UInt64),
        f("status", Utf8),
        f("seed", UInt64),
        f("beta", Float64),
        f("max_steps", UInt32),
        f("hidden", UInt32),
        f("gamma", Float64),
        f("optimizer", Utf8),
        f("lr", Float64),
        f("schedule", Utf8),
        f("lr_decay", Float64),
        f("schedule_unit", Utf8),
        f("adam_beta1", Float64),
        f("adam_beta2", Float64),
        f("adam_eps", Float64),
        f("episodes_per_iter", UInt32),
        f("m_steps", UInt32),
        f("train_episodes", UInt32),
        f("weighting", Utf8),
        f("normalize", Boolean),
        f("reduce", Utf8),
        f("baseline", Utf8),
        f("critic_hidden", UInt32),
        f("critic_lr", Float64),
        f("critic_steps", UInt32),
        f("length", Float64),
        f("masspole", Float64),
        f("masscart", Float64),
        f("force_mag", Float64),
        f("env", Utf8),
        f("chain_length", UInt32),
        f("fall_prob", Float64),
        f("fall_penalty", Float64),
        f("test_episodes", UInt32),
        f("test_greedy", Boolean),
        f("test_models", Utf8),
        f("train_episodes_recorded", UInt32),
        f("train_env_steps", UInt64),
        f("test_env_steps", UInt64),
        f("wall_s", Float64),
    ]))
}

/// `n` more copies of `x`. The batches below fill plain vectors sized once to the part's
/// rows and hand them to Arrow without a copy: through per-value builders (growing, with a
/// null bitmap none of these non-null columns needs) the batches were a quarter of the
/// writer's CPU, which on a machine whose every core trains is taken from training.
fn repeat<T: Copy>(v: &mut Vec<T>, x: T, n: usize) {
    v.resize(v.len() + n, x);
}

/// The axis columns, `n` rows per record.
struct AxisCols {
    cols: Vec<AxisCol>,
}

enum AxisCol {
    F64(Vec<f64>),
    U32(Vec<u32>),
    U64(Vec<u64>),
    Bool(BooleanBuilder),
    Str(StringBuilder),
}

impl AxisCols {
    /// Columns with room for `rows` rows.
    fn new(grid: &Grid, rows: usize) -> Self {
        let cols = grid
            .axis_names()
            .iter()
            .zip(grid.axis_kinds())
            .map(|(n, k)| match axis_type(n, k) {
                DataType::Float64 => AxisCol::F64(Vec::with_capacity(rows)),
                DataType::UInt32 => AxisCol::U32(Vec::with_capacity(rows)),
                DataType::UInt64 => AxisCol::U64(Vec::with_capacity(rows)),
                DataType::Boolean => AxisCol::Bool(BooleanBuilder::with_capacity(rows)),
                _ => AxisCol::Str(StringBuilder::new()),
            })
            .collect();
        AxisCols { cols }
    }

    /// Append `n` copies of this record's axis values.
    fn append(&mut self, r: &RunRecord, n: usize) {
        for (c, v) in self.cols.iter_mut().zip(&r.axis_values) {
            match (c, v) {
                (AxisCol::U64(b), _) => repeat(b, r.config.seed, n),
                (AxisCol::F64(b), Value::F64(x)) => repeat(b, *x, n),
                (AxisCol::F64(b), Value::U32(x)) => repeat(b, *x as f64, n),
                (AxisCol::U32(b), Value::U32(x)) => repeat(b, *x, n),
                (AxisCol::Bool(b), Value::Bool(x)) => b.append_n(n, *x),
                (AxisCol::Str(b), Value::Str(s)) => {
                    for _ in 0..n {
                        b.append_value(s);
                    }
                }
                (_, v) => unreachable!("axis value {v:?} does not match its column"),
            }
        }
    }

    fn finish(self) -> Vec<ArrayRef> {
        self.cols
            .into_iter()
            .map(|c| -> ArrayRef {
                match c {
                    AxisCol::F64(v) => Arc::new(Float64Array::from(v)),
                    AxisCol::U32(v) => Arc::new(UInt32Array::from(v)),
                    AxisCol::U64(v) => Arc::new(UInt64Array::from(v)),
                    AxisCol::Bool(mut b) => Arc::new(b.finish()),
                    AxisCol::Str(mut b) => Arc::new(b.finish()),
                }
            })
            .collect()
    }
}

/// Episode index, return and length columns, one row per episode.
#[derive(Default)]
struct Episodes {
    ep: Vec<u32>,
    ret: Vec<f64>,
    len: Vec<u32>,
}

impl Episodes {
    fn with_capacity(rows: usize) -> Self {
        Episodes {
            ep: Vec::with_capacity(rows),
            ret: Vec::with_capacity(rows),
            len: Vec::with_capacity(rows),
        }
    }

    fn append(&mut self, lens: &[u32], rets: &[f64]) {
        debug_assert_eq!(lens.len(), rets.len());
        self.ep.extend(0..lens.len() as u32);
        self.ret.extend_from_slice(rets);
        self.len.extend_from_slice(lens);
    }

    fn finish(self) -> [ArrayRef; 3] {
        [
            Arc::new(UInt32Array::from(self.ep)),
            Arc::new(Float64Array::from(self.ret)),
            Arc::new(UInt32Array::from(self.len)),
        ]
    }
}

/// Rows of `test_returns` for these records.
pub fn test_returns_batch(grid: &Grid, recs: &[RunRecord]) -> RecordBatch {
    let rows: usize = recs
        .iter()
        .flat_map(|r| r.test_lengths.iter().map(|l| l.len()))
        .sum();
    let conv = has_convention(grid);
    let mut run_id = Vec::with_capacity(rows);
    let mut axes = AxisCols::new(grid, rows);
    let mut model = Vec::with_capacity(rows);
    let mut phys_cols: [Vec<f64>; 4] = std::array::from_fn(|_| Vec::with_capacity(rows));
    let mut mconv = StringBuilder::new();
    let mut eps = Episodes::with_capacity(rows);
    for r in recs {
        for (m, (lens, rets)) in r.test_lengths.iter().zip(&r.test_returns).enumerate() {
            let n = lens.len();
            let phys = &r.config.test_models[m];
            repeat(&mut run_id, r.run_id, n);
            axes.append(r, n);
            repeat(&mut model, m as u32, n);
            let values = [phys.length, phys.masspole, phys.masscart, phys.force_mag];
            for (c, v) in phys_cols.iter_mut().zip(values) {
                repeat(c, v, n);
            }
            if conv {
                for _ in 0..n {
                    mconv.append_value(phys.convention.as_str());
                }
            }
            eps.append(lens, rets);
        }
    }
    let mut cols: Vec<ArrayRef> = vec![Arc::new(UInt64Array::from(run_id))];
    cols.extend(axes.finish());
    cols.push(Arc::new(UInt32Array::from(model)));
    cols.extend(
        phys_cols
            .into_iter()
            .map(|c| Arc::new(Float64Array::from(c)) as ArrayRef),
    );
    if conv {
        cols.push(Arc::new(mconv.finish()));
    }
    cols.extend(eps.finish());
    RecordBatch::try_new(test_returns_schema(grid), cols).expect("schema matches")
}

/// Rows of `train_curves` for these records.
pub fn train_curves_batch(grid: &Grid, recs: &[RunRecord]) -> RecordBatch {
    let rows = recs.iter().map(|r| r.train_lengths.len()).sum();
    let mut run_id = Vec::with_capacity(rows);
    let mut axes = AxisCols::new(grid, rows);
    let mut eps = Episodes::with_capacity(rows);
    for r in recs {
        let n = r.train_lengths.len();
        repeat(&mut run_id, r.run_id, n);
        axes.append(r, n);
        eps.append(&r.train_lengths, &r.train_returns);
    }
    let mut cols: Vec<ArrayRef> = vec![Arc::new(UInt64Array::from(run_id))];
    cols.extend(axes.finish());
    cols.extend(eps.finish());
    RecordBatch::try_new(train_curves_schema(grid), cols).expect("schema matches")
}

fn enum_name<T: serde::Serialize>(v: &T) -> String {
    match serde_json::to_value(v).expect("serialises") {
        serde_json::Value::String(s) => s,
        other => other.to_string(),
    }
}

/// Rows of `runs` for these records.
pub fn runs_batch(recs: &[RunRecord]) -> RecordBatch {
    let u64s = |f: &dyn Fn(&RunRecord) -> u64| -> ArrayRef {
        Arc::new(arrow_array::UInt64Array::from_iter_values(
            recs.iter().map(f),
        ))
    };
    let u32s = |f: &dyn Fn(&RunRecord) -> u32| -> ArrayRef {
        Arc::new(arrow_array::UInt32Array::from_iter_values(
            recs.iter().map(f),
        ))
    };
    let f64s = |f: &dyn Fn(&RunRecord) -> f64| -> ArrayRef {
        Arc::new(arrow_array::Float64Array::from_iter_values(
            recs.iter().map(f),
        ))
    };
    let strs = |f: &dyn Fn(&RunRecord) -> String| -> ArrayRef {
        Arc::new(arrow_array::StringArray::from_iter_values(
            recs.iter().map(f),
        ))
    };
    let bools = |f: &dyn Fn(&RunRecord) -> bool| -> ArrayRef {
        Arc::new(arrow_array::BooleanArray::from(
            recs.iter().map(f).collect::<Vec<_>>(),
        ))
    };
    let cols: Vec<ArrayRef> = vec![
        u64s(&|r| r.run_id),
        strs(&|r| r.status.as_str().to_string()),
        u64s(&|r| r.config.seed),
        f64s(&|r| r.config.beta),
        u32s(&|r| r.config.max_steps),
        u32s(&|r| r.config.hidden),
        f64s(&|r| r.config.gamma),
        strs(&|r| enum_name(&r.config.optimizer)),
        f64s(&|r| r.config.lr),
        strs(&|r| enum_name(&r.config.schedule)),
        f64s(&|r| r.config.lr_decay),
        strs(&|r| enum_name(&r.config.schedule_unit)),
        f64s(&|r| r.config.adam_beta1),
        f64s(&|r| r.config.adam_beta2),
        f64s(&|r| r.config.adam_eps),
        u32s(&|r| r.config.episodes_per_iter),
        u32s(&|r| r.config.m_steps),
        u32s(&|r| r.config.train_episodes),
        strs(&|r| enum_name(&r.config.weighting)),
        bools(&|r| r.config.normalize),
        strs(&|r| enum_name(&r.config.reduce)),
        strs(&|r| enum_name(&r.config.baseline)),
        u32s(&|r| r.config.critic_hidden),
        f64s(&|r| r.config.effective_critic_lr()),
        u32s(&|r| r.config.critic_steps),
        f64s(&|r| r.config.train_model.length),
        f64s(&|r| r.config.train_model.masspole),
        f64s(&|r| r.config.train_model.masscart),
        f64s(&|r| r.config.train_model.force_mag),
        strs(&|r| r.config.env.as_str().to_string()),
        u32s(&|r| r.config.chain.chain_length),
        f64s(&|r| r.config.chain.fall_prob),
        f64s(&|r| r.config.chain.fall_penalty),
        u32s(&|r| r.config.test_episodes),
        bools(&|r| r.config.test_greedy),
        strs(&|r| serde_json::to_string(&r.config.test_models).expect("serialises")),
        u32s(&|r| r.train_lengths.len() as u32),
        u64s(&|r| r.train_env_steps),
        u64s(&|r| r.test_env_steps),
        f64s(&|r| r.wall_s),
    ];
    RecordBatch::try_new(runs_schema(), cols).expect("schema matches")
}
