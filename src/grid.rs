//! YAML grids: parse, validate once at the edge, expand into runs.
//!
//! A grid file names the experiment, overrides any of the paper's defaults in `config:`,
//! gives any key a list in `grid:` (the runs are the Cartesian product, seeds innermost),
//! and lists the test-time models in `test:`:
//!
//! ```yaml
//! name: paper
//! config: { baseline: none }        # any RunConfig key (see README), optional
//! grid:
//!   beta: [-0.01, 0.0, 0.01]        # any config key may be a list
//!   seeds: 100                      # 0..99; or a list [1, 5, 9]; or {start: 0, end: 100}
//! test:
//!   episodes: 500
//!   greedy: false
//!   models: [{length: 0.3}, {length: 0.5}]   # each agent is tested under every model
//! ```
//!
//! Every bad input — unknown key, wrong type, non-finite β, zero episodes, γ outside (0, 1],
//! empty or duplicated axis values — is a [`GridError`] naming the file, line, column, key
//! and value, before anything runs. Past this module, configurations are trusted.

use crate::cartpole::Physics;
use crate::config::{check_physics, RunConfig};
use serde::de::{self, DeserializeSeed, MapAccess, SeqAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize};
use std::fmt;
use std::path::Path;

/// The built-in default grid: the paper's sweep.
pub const PAPER_YAML: &str = include_str!("../experiments/paper.yaml");

/// A bad grid file, with where and why.
#[derive(Debug, thiserror::Error)]
#[error("{file}{loc}: {msg}")]
pub struct GridError {
    pub file: String,
    pub loc: String,
    pub msg: String,
}

/// The typed value of a configuration key.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Value {
    Bool(bool),
    U32(u32),
    F64(f64),
    Str(String),
}

impl fmt::Display for Value {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Value::Bool(b) => write!(f, "{b}"),
            Value::U32(v) => write!(f, "{v}"),
            Value::F64(v) => write!(f, "{v:?}"),
            Value::Str(s) => write!(f, "{s}"),
        }
    }
}

/// Kind of a configuration key, which fixes its YAML type and its Parquet column type.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    F64,
    U32,
    Bool,
    /// One of a fixed set of names.
    Enum(&'static [&'static str]),
}

/// Every key of `config:` and `grid:`, with its kind. Physical keys set the training model.
pub const KEYS: &[(&str, Kind)] = &[
    ("beta", Kind::F64),
    ("max_steps", Kind::U32),
    ("hidden", Kind::U32),
    ("gamma", Kind::F64),
    ("optimizer", Kind::Enum(&["adam", "sgd"])),
    ("lr", Kind::F64),
    (
        "schedule",
        Kind::Enum(&["constant", "exponential", "inverse"]),
    ),
    ("lr_decay", Kind::F64),
    ("schedule_unit", Kind::Enum(&["iteration", "step"])),
    ("adam_beta1", Kind::F64),
    ("adam_beta2", Kind::F64),
    ("adam_eps", Kind::F64),
    ("episodes_per_iter", Kind::U32),
    ("m_steps", Kind::U32),
    ("train_episodes", Kind::U32),
    ("weighting", Kind::Enum(&["reward_to_go", "trajectory"])),
    ("normalize", Kind::Bool),
    ("reduce", Kind::Enum(&["sum", "mean"])),
    (
        "baseline",
        Kind::Enum(&["none", "batch_mean", "standardize", "critic"]),
    ),
    ("critic_hidden", Kind::U32),
    ("critic_lr", Kind::F64),
    ("critic_steps", Kind::U32),
    ("length", Kind::F64),
    ("masspole", Kind::F64),
    ("masscart", Kind::F64),
    ("force_mag", Kind::F64),
    ("env", Kind::Enum(&["cartpole", "risky_chain"])),
    ("chain_length", Kind::U32),
    ("fall_prob", Kind::F64),
    ("fall_penalty", Kind::F64),
];

fn kind_of(key: &str) -> Option<Kind> {
    KEYS.iter().find(|(k, _)| *k == key).map(|(_, k)| *k)
}

fn key_names() -> String {
    KEYS.iter().map(|(k, _)| *k).collect::<Vec<_>>().join(", ")
}

fn e<T: serde::de::DeserializeOwned>(s: serde_json::Value) -> T {
    serde_json::from_value(s).expect("enum name checked")
}

/// Set `key` to `v` in `cfg`. `v` has already been type-checked against the key's kind.
pub fn set_key(cfg: &mut RunConfig, key: &str, v: &Value) {
    let f = || match v {
        Value::F64(x) => *x,
        Value::U32(x) => *x as f64,
        _ => unreachable!("type-checked"),
    };
    let u = || match v {
        Value::U32(x) => *x,
        _ => unreachable!("type-checked"),
    };
    let b = || matches!(v, Value::Bool(true));
    let s = || match v {
        Value::Str(s) => serde_json::Value::String(s.clone()),
        _ => unreachable!("type-checked"),
    };
    match key {
        "beta" => cfg.beta = f(),
        "max_steps" => cfg.max_steps = u(),
        "hidden" => cfg.hidden = u(),
        "gamma" => cfg.gamma = f(),
        "optimizer" => cfg.optimizer = e(s()),
        "lr" => cfg.lr = f(),
        "schedule" => cfg.schedule = e(s()),
        "lr_decay" => cfg.lr_decay = f(),
        "schedule_unit" => cfg.schedule_unit = e(s()),
        "adam_beta1" => cfg.adam_beta1 = f(),
        "adam_beta2" => cfg.adam_beta2 = f(),
        "adam_eps" => cfg.adam_eps = f(),
        "episodes_per_iter" => cfg.episodes_per_iter = u(),
        "m_steps" => cfg.m_steps = u(),
        "train_episodes" => cfg.train_episodes = u(),
        "weighting" => cfg.weighting = e(s()),
        "normalize" => cfg.normalize = b(),
        "reduce" => cfg.reduce = e(s()),
        "baseline" => cfg.baseline = e(s()),
        "critic_hidden" => cfg.critic_hidden = u(),
        "critic_lr" => cfg.critic_lr = Some(f()),
        "critic_steps" => cfg.critic_steps = u(),
        "length" => cfg.train_model.length = f(),
        "masspole" => cfg.train_model.masspole = f(),
        "masscart" => cfg.train_model.masscart = f(),
        "force_mag" => cfg.train_model.force_mag = f(),
        "env" => cfg.env = e(s()),
        "chain_length" => cfg.chain.chain_length = u(),
        "fall_prob" => cfg.chain.fall_prob = f(),
        "fall_penalty" => cfg.chain.fall_penalty = f(),
        _ => unreachable!("key checked: {key}"),
    }
}

/// Check one value of `key` in isolation (against the paper's defaults elsewhere).
fn check_value(key: &str, v: &Value) -> Result<(), String> {
    let mut c = RunConfig::default();
    set_key(&mut c, key, v);
    // Only this key is judged here; how it combines with others is checked per run.
    if key == "episodes_per_iter" {
        c.train_episodes = c.episodes_per_iter.max(1);
    }
    if matches!(key, "chain_length" | "fall_prob" | "fall_penalty") {
        c.env = crate::env::EnvKind::RiskyChain;
    }
    c.check()
        .map_err(|m| format!("key `{key}`: invalid value {v}: {m}"))
}

/// A value of a known key, type-checked and validated while the YAML parser still knows
/// where it is (so the error carries the value's line and column).
struct ValueSeed<'a>(&'a str, Kind);

impl<'de> DeserializeSeed<'de> for ValueSeed<'_> {
    type Value = Value;
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<Value, D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for ValueSeed<'_> {
    type Value = Value;
    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        match self.1 {
            Kind::F64 => write!(f, "a number for key `{}`", self.0),
            Kind::U32 => write!(f, "a non-negative integer for key `{}`", self.0),
            Kind::Bool => write!(f, "true or false for key `{}`", self.0),
            Kind::Enum(names) => write!(f, "one of {} for key `{}`", names.join(", "), self.0),
        }
    }
    fn visit_bool<E: de::Error>(self, b: bool) -> Result<Value, E> {
        match self.1 {
            Kind::Bool => Ok(Value::Bool(b)),
            _ => Err(E::invalid_type(de::Unexpected::Bool(b), &self)),
        }
    }
    fn visit_i64<E: de::Error>(self, v: i64) -> Result<Value, E> {
        match self.1 {
            Kind::F64 => self.checked(Value::F64(v as f64)),
            Kind::U32 => match u32::try_from(v) {
                Ok(u) => self.checked(Value::U32(u)),
                Err(_) => Err(E::invalid_value(de::Unexpected::Signed(v), &self)),
            },
            _ => Err(E::invalid_type(de::Unexpected::Signed(v), &self)),
        }
    }
    fn visit_u64<E: de::Error>(self, v: u64) -> Result<Value, E> {
        match self.1 {
            Kind::F64 => self.checked(Value::F64(v as f64)),
            Kind::U32 => match u32::try_from(v) {
                Ok(u) => self.checked(Value::U32(u)),
                Err(_) => Err(E::invalid_value(de::Unexpected::Unsigned(v), &self)),
            },
            _ => Err(E::invalid_type(de::Unexpected::Unsigned(v), &self)),
        }
    }
    fn visit_f64<E: de::Error>(self, v: f64) -> Result<Value, E> {
        match self.1 {
            Kind::F64 => self.checked(Value::F64(v)),
            _ => Err(E::invalid_type(de::Unexpected::Float(v), &self)),
        }
    }
    fn visit_str<E: de::Error>(self, s: &str) -> Result<Value, E> {
        match self.1 {
            Kind::Enum(names) if names.contains(&s) => Ok(Value::Str(s.to_string())),
            _ => Err(E::invalid_value(de::Unexpected::Str(s), &self)),
        }
    }
}

impl ValueSeed<'_> {
    fn checked<E: de::Error>(&self, v: Value) -> Result<Value, E> {
        check_value(self.0, &v).map_err(E::custom)?;
        Ok(v)
    }
}

/// A key of `config:` or `grid:`, rejected while the parser still knows where it is.
struct KeySeed {
    /// Where the key appears, for the message ("config" or "grid axis").
    section: &'static str,
    allow_seeds: bool,
}

impl<'de> DeserializeSeed<'de> for KeySeed {
    type Value = (String, Option<Kind>);
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
        d.deserialize_str(self)
    }
}

impl<'de> Visitor<'de> for KeySeed {
    type Value = (String, Option<Kind>);
    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(f, "a configuration key")
    }
    fn visit_str<E: de::Error>(self, k: &str) -> Result<Self::Value, E> {
        if self.allow_seeds && (k == "seeds" || k == "seed") {
            return Ok((k.to_string(), None));
        }
        match kind_of(k) {
            Some(kind) => Ok((k.to_string(), Some(kind))),
            None => Err(E::custom(format!(
                "unknown {} `{k}` (known keys: {}{})",
                self.section,
                if self.allow_seeds { "seeds, " } else { "" },
                key_names()
            ))),
        }
    }
}

/// A non-empty list of distinct values of one key.
struct ListSeed<'a>(&'a str, Kind);

impl<'de> DeserializeSeed<'de> for ListSeed<'_> {
    type Value = Vec<Value>;
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<Vec<Value>, D::Error> {
        d.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for ListSeed<'_> {
    type Value = Vec<Value>;
    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(f, "a list of values for grid axis `{}`", self.0)
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Vec<Value>, A::Error> {
        let mut out: Vec<Value> = Vec::new();
        while let Some(v) = seq.next_element_seed(ValueSeed(self.0, self.1))? {
            if out.contains(&v) {
                return Err(de::Error::custom(format!(
                    "grid axis `{}`: duplicate value {v}",
                    self.0
                )));
            }
            out.push(v);
        }
        if out.is_empty() {
            return Err(de::Error::custom(format!(
                "grid axis `{}`: empty list (give at least one value)",
                self.0
            )));
        }
        Ok(out)
    }
}

/// `config:` — single values, in file order.
struct Patch(Vec<(String, Value)>);

impl<'de> Deserialize<'de> for Patch {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Patch;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                write!(f, "a mapping of configuration keys")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut m: A) -> Result<Patch, A::Error> {
                let mut out: Vec<(String, Value)> = Vec::new();
                let seed = || KeySeed {
                    section: "key",
                    allow_seeds: false,
                };
                while let Some((k, kind)) = m.next_key_seed(seed())? {
                    let kind = kind.expect("config keys have kinds");
                    let v = m.next_value_seed(ValueSeed(&k, kind))?;
                    out.push((k, v));
                }
                Ok(Patch(out))
            }
        }
        d.deserialize_map(V)
    }
}

/// Seeds: a count (0..n), a list, or a half-open range.
#[derive(Clone, Debug, PartialEq)]
pub struct Seeds(pub Vec<u64>);

impl<'de> Deserialize<'de> for Seeds {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(deny_unknown_fields)]
        struct Range {
            start: u64,
            end: u64,
        }
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Seeds;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                write!(
                    f,
                    "seeds as a count (100), a list ([1, 2]) or a range ({{start: 0, end: 100}})"
                )
            }
            fn visit_u64<E: de::Error>(self, n: u64) -> Result<Seeds, E> {
                if n == 0 {
                    return Err(E::custom(
                        "key `seeds`: invalid value 0: need at least one seed",
                    ));
                }
                Ok(Seeds((0..n).collect()))
            }
            fn visit_i64<E: de::Error>(self, n: i64) -> Result<Seeds, E> {
                if n <= 0 {
                    return Err(E::custom(format!(
                        "key `seeds`: invalid value {n}: need at least one seed"
                    )));
                }
                self.visit_u64(n as u64)
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Seeds, A::Error> {
                let mut out = Vec::new();
                while let Some(s) = seq.next_element::<u64>()? {
                    if out.contains(&s) {
                        return Err(de::Error::custom(format!(
                            "key `seeds`: duplicate value {s}"
                        )));
                    }
                    out.push(s);
                }
                if out.is_empty() {
                    return Err(de::Error::custom("key `seeds`: empty list"));
                }
                Ok(Seeds(out))
            }
            fn visit_map<A: MapAccess<'de>>(self, m: A) -> Result<Seeds, A::Error> {
                let r = Range::deserialize(de::value::MapAccessDeserializer::new(m))?;
                if r.end <= r.start {
                    return Err(de::Error::custom(format!(
                        "key `seeds`: empty range start {} .. end {}",
                        r.start, r.end
                    )));
                }
                Ok(Seeds((r.start..r.end).collect()))
            }
        }
        d.deserialize_any(V)
    }
}

/// `grid:` — axes in file order, plus seeds.
struct Axes {
    axes: Vec<(String, Vec<Value>)>,
    seeds: Option<Seeds>,
}

impl<'de> Deserialize<'de> for Axes {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Axes;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                write!(f, "a mapping from configuration keys to lists of values")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut m: A) -> Result<Axes, A::Error> {
                let mut axes: Vec<(String, Vec<Value>)> = Vec::new();
                let mut seeds = None;
                let seed = || KeySeed {
                    section: "grid axis",
                    allow_seeds: true,
                };
                while let Some((k, kind)) = m.next_key_seed(seed())? {
                    let Some(kind) = kind else {
                        seeds = Some(m.next_value::<Seeds>()?);
                        continue;
                    };
                    let vals = m.next_value_seed(ListSeed(&k, kind))?;
                    axes.push((k, vals));
                }
                Ok(Axes { axes, seeds })
            }
        }
        d.deserialize_map(V)
    }
}

/// A test-time model: physical parameters that differ from the nominal ones.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelSpec {
    length: Option<f64>,
    masspole: Option<f64>,
    masscart: Option<f64>,
    force_mag: Option<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TestSpec {
    episodes: Option<u32>,
    greedy: Option<bool>,
    models: Option<Vec<ModelSpec>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct GridFile {
    name: String,
    #[serde(default)]
    description: Option<String>,
    #[serde(default)]
    config: Option<Patch>,
    #[serde(default)]
    grid: Option<Axes>,
    #[serde(default)]
    test: Option<TestSpec>,
}

/// A grid after validation: everything needed to enumerate its runs, and nothing else.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Grid {
    pub name: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub description: Option<String>,
    /// The base configuration (defaults with `config:` applied; seed and β are per run).
    pub base: RunConfig,
    /// Grid axes in file order (seeds excluded).
    pub axes: Vec<(String, Vec<Value>)>,
    pub seeds: Vec<u64>,
}

/// One run of a grid.
#[derive(Clone, Debug, PartialEq)]
pub struct RunSpec {
    /// Position in the grid's Cartesian product (axes in file order, seeds innermost).
    pub run_id: u64,
    pub config: RunConfig,
    /// The value of every axis for this run, in [`Grid::axis_names`] order.
    pub axis_values: Vec<Value>,
}

impl Grid {
    /// Parse and validate a grid file's text. `file` is used in error messages.
    pub fn parse(text: &str, file: &str) -> Result<Grid, GridError> {
        // A resolved grid (`DIR/grid.yaml`) is accepted too, so a dataset can be resumed
        // or completed from its own directory.
        if let Ok(serde_norway::Value::Mapping(m)) = serde_norway::from_str(text) {
            if m.contains_key("base") && m.contains_key("axes") {
                return Self::parse_resolved(text, file);
            }
        }
        let raw: GridFile = serde_norway::from_str(text).map_err(|e| {
            let loc = e
                .location()
                .map(|l| format!(":{}:{}", l.line(), l.column()))
                .unwrap_or_default();
            // serde_norway appends "at line L column C" itself; keep our own form only.
            let msg = e.to_string();
            let msg = match msg.rfind(" at line ") {
                Some(i) if loc.len() > 1 => msg[..i].to_string(),
                _ => msg,
            };
            GridError {
                file: file.to_string(),
                loc,
                msg,
            }
        })?;
        let err = |msg: String| GridError {
            file: file.to_string(),
            loc: String::new(),
            msg,
        };
        if raw.name.trim().is_empty() || raw.name.contains(['/', '\\']) {
            return Err(err(format!(
                "key `name`: invalid value {:?}: a non-empty name without path separators",
                raw.name
            )));
        }
        let mut base = RunConfig::default();
        for (k, v) in raw.config.map(|p| p.0).unwrap_or_default() {
            set_key(&mut base, &k, &v);
        }
        let (axes, seeds) = match raw.grid {
            Some(a) => (a.axes, a.seeds.map(|s| s.0).unwrap_or_else(|| vec![0])),
            None => (Vec::new(), vec![0]),
        };
        if let Some(t) = raw.test {
            if let Some(e) = t.episodes {
                base.test_episodes = e;
            }
            if let Some(g) = t.greedy {
                base.test_greedy = g;
            }
            if let Some(ms) = t.models {
                if ms.is_empty() {
                    return Err(err("key `test.models`: empty list".into()));
                }
                base.test_models = ms
                    .iter()
                    .map(|m| {
                        let d = Physics::default();
                        Physics {
                            length: m.length.unwrap_or(d.length),
                            masspole: m.masspole.unwrap_or(d.masspole),
                            masscart: m.masscart.unwrap_or(d.masscart),
                            force_mag: m.force_mag.unwrap_or(d.force_mag),
                            ..d
                        }
                    })
                    .collect();
                for (i, m) in base.test_models.iter().enumerate() {
                    check_physics(&format!("test.models[{i}]"), m).map_err(err)?;
                    if base.test_models[..i].contains(m) {
                        return Err(err(format!("key `test.models`: model {i} is a duplicate")));
                    }
                }
            }
        }
        let grid = Grid {
            name: raw.name,
            description: raw.description,
            base,
            axes,
            seeds,
        };
        // Cross-key checks (e.g. train_episodes vs episodes_per_iter) on every run.
        for r in grid.runs() {
            r.config.check().map_err(|m| {
                let where_ = grid
                    .axis_names()
                    .iter()
                    .zip(&r.axis_values)
                    .map(|(k, v)| format!("{k}={v}"))
                    .collect::<Vec<_>>()
                    .join(", ");
                GridError {
                    file: file.to_string(),
                    loc: key_location(text, &m),
                    msg: format!("run {} ({where_}): {m}", r.run_id),
                }
            })?;
        }
        Ok(grid)
    }

    fn parse_resolved(text: &str, file: &str) -> Result<Grid, GridError> {
        let grid: Grid = serde_norway::from_str(text).map_err(|e| GridError {
            file: file.to_string(),
            loc: e
                .location()
                .map(|l| format!(":{}:{}", l.line(), l.column()))
                .unwrap_or_default(),
            msg: format!("not a valid resolved grid: {e}"),
        })?;
        for r in grid.runs() {
            r.config.check().map_err(|m| GridError {
                file: file.to_string(),
                loc: String::new(),
                msg: format!("run {}: {m}", r.run_id),
            })?;
        }
        Ok(grid)
    }

    /// Read and validate a grid file.
    pub fn load(path: &Path) -> Result<Grid, GridError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| GridError {
            file: file.clone(),
            loc: String::new(),
            msg: format!("cannot read: {e}"),
        })?;
        Grid::parse(&text, &file)
    }

    /// The built-in paper grid.
    pub fn paper() -> Grid {
        Grid::parse(PAPER_YAML, "experiments/paper.yaml (built in)")
            .expect("built-in grid is valid")
    }

    /// Column names of the axes: `beta` and `seed` always, then the other axes in file
    /// order (β first even when it is not an axis: every analysis groups by it).
    pub fn axis_names(&self) -> Vec<String> {
        let mut v = vec!["beta".to_string(), "seed".to_string()];
        v.extend(
            self.axes
                .iter()
                .filter(|(k, _)| k != "beta")
                .map(|(k, _)| k.clone()),
        );
        v
    }

    /// Kind of each axis column, aligned with [`Grid::axis_names`] (seed is `U32`-like but
    /// reported separately as u64 by the store).
    pub fn axis_kinds(&self) -> Vec<Option<Kind>> {
        self.axis_names()
            .iter()
            .map(|k| if k == "seed" { None } else { kind_of(k) })
            .collect()
    }

    /// Number of runs.
    pub fn n_runs(&self) -> u64 {
        self.axes
            .iter()
            .map(|(_, v)| v.len() as u64)
            .product::<u64>()
            * self.seeds.len() as u64
    }

    /// Every run, in run_id order.
    pub fn runs(&self) -> impl Iterator<Item = RunSpec> + '_ {
        (0..self.n_runs()).map(move |id| self.run(id))
    }

    /// The run with this id (mixed-radix decoding of the product, seeds fastest).
    pub fn run(&self, run_id: u64) -> RunSpec {
        let ns = self.seeds.len() as u64;
        let seed = self.seeds[(run_id % ns) as usize];
        let mut rest = run_id / ns;
        let mut cfg = self.base.clone();
        let mut picked: Vec<(String, Value)> = Vec::with_capacity(self.axes.len());
        for (k, vals) in self.axes.iter().rev() {
            let n = vals.len() as u64;
            let v = &vals[(rest % n) as usize];
            rest /= n;
            set_key(&mut cfg, k, v);
            picked.push((k.clone(), v.clone()));
        }
        cfg.seed = seed;
        let axis_values = self
            .axis_names()
            .iter()
            .map(|name| match name.as_str() {
                "beta" => Value::F64(cfg.beta),
                "seed" => Value::U32(0), // placeholder; the store writes seed from config
                _ => picked
                    .iter()
                    .find(|(k, _)| k == name)
                    .map(|(_, v)| v.clone())
                    .expect("axis present"),
            })
            .collect();
        RunSpec {
            run_id,
            config: cfg,
            axis_values,
        }
    }

    /// The resolved grid as YAML: what `DIR/grid.yaml` holds, and what a resumed run must
    /// match exactly.
    pub fn resolved_yaml(&self) -> String {
        serde_norway::to_string(self).expect("grid serialises")
    }

    /// The resolved grid as JSON (for Parquet footers).
    pub fn resolved_json(&self) -> String {
        serde_json::to_string(self).expect("grid serialises")
    }
}

/// `:line:col` of the first place `text` writes the key that a cross-key message names
/// ("key `k`: …") as a mapping key (`k:` at a line's start, or after `{`, `,` or a space);
/// empty if there is none. Cross-key rules are checked per run, after parsing, so this is
/// how their errors still point into the file.
fn key_location(text: &str, msg: &str) -> String {
    let Some(key) = msg
        .strip_prefix("key `")
        .and_then(|r| r.split_once('`'))
        .map(|(k, _)| k)
    else {
        return String::new();
    };
    for (i, line) in text.lines().enumerate() {
        let mut from = 0;
        while let Some(j) = line[from..].find(key).map(|j| j + from) {
            let before_ok = line[..j]
                .chars()
                .next_back()
                .is_none_or(|c| c == '{' || c == ',' || c.is_whitespace());
            let after = line[j + key.len()..].trim_start();
            if before_ok && after.starts_with(':') && !line[..j].contains('#') {
                return format!(":{}:{}", i + 1, line[..j].chars().count() + 1);
            }
            from = j + key.len();
        }
    }
    String::new()
}

/// Parse `I/N` (0 ≤ I < N).
pub fn parse_shard(s: &str) -> Result<(u64, u64), String> {
    let (i, n) = s
        .split_once('/')
        .ok_or_else(|| format!("--shard {s:?}: expected I/N, e.g. 0/4"))?;
    let i: u64 = i
        .trim()
        .parse()
        .map_err(|_| format!("--shard {s:?}: I is not a non-negative integer"))?;
    let n: u64 = n
        .trim()
        .parse()
        .map_err(|_| format!("--shard {s:?}: N is not a positive integer"))?;
    if n == 0 || i >= n {
        return Err(format!("--shard {s:?}: need 0 <= I < N"));
    }
    Ok((i, n))
}
