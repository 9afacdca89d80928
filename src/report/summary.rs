//! The machine-readable summary: `summary.csv` (written with the `csv` crate) and
//! `summary.json` (serialised with serde), one row per group with the same columns at
//! full precision (shortest representation that round-trips to the same `f64`).

use std::io;

use serde::ser::SerializeMap;
use serde::{Serialize, Serializer};

use super::aggregate::{has_paired, GroupRow, Paired};
use super::group::Grouping;
use super::load::{AxisValue, Dataset, RunCounts, MODEL_PARAMS};
use super::number::{fmt_plain, normalize_zero};
use super::options::{ReportOptions, LEVEL};
use super::statistic::Stat;
use super::worst::Worst;

/// Column names of summary.csv (and keys of each summary.json row).
pub fn summary_columns(g: &Grouping, paired: bool, stats_list: &[Stat]) -> Vec<String> {
    let mut cols = g.axes.clone();
    if g.by_model {
        cols.push("model".into());
        for p in MODEL_PARAMS {
            cols.push(format!("model_{p}"));
        }
    }
    cols.extend(["n_seeds", "n_diverged", "n_test_episodes"].map(String::from));
    for st in stats_list {
        for suf in ["mean", "lo", "hi"] {
            cols.push(format!("{}_{suf}", st.key));
        }
    }
    if paired {
        cols.push("n_pairs".into());
        for st in stats_list {
            for suf in ["diff_mean", "diff_lo", "diff_hi", "diff_p", "diff_p_holm"] {
                cols.push(format!("{}_{suf}", st.key));
            }
        }
        cols.extend(["p_improve", "p_improve_lo", "p_improve_hi"].map(String::from));
    }
    cols
}

/// A cell of the machine-readable summary.
#[derive(Debug, Clone)]
enum Cell {
    Key(AxisValue),
    Int(usize),
    Num(f64),
    Missing,
}

impl Cell {
    /// The CSV field: keys as printed, numbers at full precision, empty if missing / NaN.
    fn csv(&self) -> String {
        match self {
            Cell::Key(v) => v.to_string(),
            Cell::Int(i) => i.to_string(),
            Cell::Num(v) if v.is_finite() => fmt_plain(*v),
            Cell::Num(_) | Cell::Missing => String::new(),
        }
    }
}

impl Serialize for Cell {
    /// Keys as JSON numbers / strings / booleans, NaN and missing as `null`, `-0` as 0.
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Cell::Key(AxisValue::Float(v)) | Cell::Num(v) if v.is_finite() => {
                s.serialize_f64(normalize_zero(*v))
            }
            Cell::Key(AxisValue::Float(_)) | Cell::Num(_) | Cell::Missing => s.serialize_none(),
            Cell::Key(AxisValue::UInt(v)) => s.serialize_u64(*v),
            Cell::Key(AxisValue::Int(v)) => s.serialize_i64(*v),
            Cell::Key(AxisValue::Bool(v)) => s.serialize_bool(*v),
            Cell::Key(AxisValue::Str(v)) => s.serialize_str(v),
            Cell::Int(i) => s.serialize_u64(*i as u64),
        }
    }
}

fn summary_cells(r: &GroupRow, g: &Grouping, paired: bool) -> Vec<Cell> {
    let mut c: Vec<Cell> = r.key.axes.iter().cloned().map(Cell::Key).collect();
    if g.by_model {
        match (r.key.model, r.model) {
            (Some(m), Some(info)) => {
                c.push(Cell::Int(m as usize));
                c.extend(info.params().map(Cell::Num));
            }
            _ => c.extend(std::iter::repeat_n(Cell::Missing, 5)),
        }
    }
    c.push(Cell::Int(r.n_seeds));
    c.push(Cell::Int(r.n_diverged));
    c.push(Cell::Int(r.n_test_episodes));
    for ci in &r.stats {
        c.extend([Cell::Num(ci.point), Cell::Num(ci.lo), Cell::Num(ci.hi)]);
    }
    if paired {
        match &r.paired {
            Paired::Diff {
                n_pairs,
                diff,
                p,
                p_holm,
                p_improve,
            } => {
                c.push(Cell::Int(*n_pairs));
                for ((ci, pv), ph) in diff.iter().zip(p).zip(p_holm) {
                    c.extend([
                        Cell::Num(ci.point),
                        Cell::Num(ci.lo),
                        Cell::Num(ci.hi),
                        Cell::Num(*pv),
                        Cell::Num(*ph),
                    ]);
                }
                c.extend([
                    Cell::Num(p_improve.point),
                    Cell::Num(p_improve.lo),
                    Cell::Num(p_improve.hi),
                ]);
            }
            _ => c.extend(std::iter::repeat_n(
                Cell::Missing,
                1 + 5 * r.stats.len() + 3,
            )),
        }
    }
    c
}

/// summary.csv: header + one line per group, full precision.
pub fn summary_csv(rows: &[GroupRow], g: &Grouping, stats_list: &[Stat]) -> String {
    let paired = has_paired(rows);
    let mut w = csv::WriterBuilder::new()
        .flexible(true)
        .from_writer(Vec::new());
    let write = |w: &mut csv::Writer<Vec<u8>>, rec: Vec<String>| {
        w.write_record(rec)
            .expect("writing into memory cannot fail")
    };
    write(&mut w, summary_columns(g, paired, stats_list));
    for r in rows {
        write(
            &mut w,
            summary_cells(r, g, paired).iter().map(Cell::csv).collect(),
        );
    }
    let bytes = w.into_inner().expect("writing into memory cannot fail");
    String::from_utf8(bytes).expect("the fields are UTF-8")
}

/// The settings object of summary.json (keys in alphabetical order).
#[derive(Serialize)]
pub struct Settings {
    pub axes: Vec<String>,
    pub bootstrap_reps: usize,
    pub bootstrap_seed: u64,
    pub by_model: bool,
    pub ce_beta: Vec<f64>,
    pub dataset: String,
    pub dataset_rsem_version: Option<String>,
    pub diverged: &'static str,
    pub grouping: Vec<String>,
    pub level: f64,
    pub n_diverged: usize,
    pub n_missing: usize,
    pub n_runs: usize,
    pub n_used: usize,
    pub rsem_version: &'static str,
    pub sigma: f64,
    pub threshold: f64,
    pub window: usize,
    pub worst_return: Option<f64>,
}

impl Settings {
    pub fn new(
        opts: &ReportOptions,
        ds: &Dataset,
        g: &Grouping,
        n: RunCounts,
        worst: Option<&Worst>,
    ) -> Settings {
        Settings {
            axes: ds.axes.clone(),
            bootstrap_reps: opts.bootstrap_reps,
            bootstrap_seed: opts.bootstrap_seed,
            by_model: g.by_model,
            ce_beta: opts.ce_betas.clone(),
            dataset: opts.dir.display().to_string(),
            dataset_rsem_version: ds.version.clone(),
            diverged: opts.diverged.name(),
            grouping: g.axes.clone(),
            level: LEVEL,
            n_diverged: n.n_diverged,
            n_missing: n.n_missing,
            n_runs: n.n_runs,
            n_used: n.n_used,
            rsem_version: env!("CARGO_PKG_VERSION"),
            sigma: opts.sigma,
            threshold: opts.threshold,
            window: opts.window,
            worst_return: worst.and_then(|w| w.uniform),
        }
    }
}

/// One summary.json row: the summary.csv columns as keys, in column order.
struct Row<'a> {
    cols: &'a [String],
    cells: Vec<Cell>,
}

impl Serialize for Row<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(Some(self.cols.len()))?;
        for (k, c) in self.cols.iter().zip(&self.cells) {
            m.serialize_entry(k, c)?;
        }
        m.end()
    }
}

#[derive(Serialize)]
struct SummaryJson<'a> {
    settings: &'a Settings,
    rows: Vec<Row<'a>>,
}

/// summary.json: `{"settings": {…}, "rows": [{…}, …]}` — one line for the settings
/// (compact) and one per row (`"key": value, …`), so that a diff of two reports shows
/// which groups changed.
pub fn summary_json(
    settings: &Settings,
    rows: &[GroupRow],
    g: &Grouping,
    stats_list: &[Stat],
) -> String {
    let paired = has_paired(rows);
    let cols = summary_columns(g, paired, stats_list);
    let doc = SummaryJson {
        settings,
        rows: rows
            .iter()
            .map(|r| Row {
                cols: &cols,
                cells: summary_cells(r, g, paired),
            })
            .collect(),
    };
    let mut out = Vec::new();
    let mut ser = serde_json::Serializer::with_formatter(&mut out, LineFormatter::default());
    doc.serialize(&mut ser)
        .expect("serialising into memory cannot fail");
    out.push(b'\n');
    String::from_utf8(out).expect("serde_json writes UTF-8")
}

/// The layout of summary.json: the top-level object and the rows array one entry per
/// line, each row with `", "` and `": "` separators, everything else compact.
#[derive(Default)]
struct LineFormatter {
    /// Open containers: (is an object, has an entry yet).
    open: Vec<(bool, bool)>,
}

impl LineFormatter {
    /// Whether the innermost open container is laid out one entry per line: the
    /// top-level object and the array directly in it.
    fn lined(&self) -> bool {
        match self.open.len() {
            1 => true,
            2 => !self.open[1].0,
            _ => false,
        }
    }

    /// Whether the innermost open container is a row (an object in the lined array).
    fn spaced(&self) -> bool {
        self.open.len() == 3 && !self.open[1].0 && self.open[2].0
    }

    fn entry<W: ?Sized + io::Write>(&mut self, w: &mut W, first: bool) -> io::Result<()> {
        let lined = self.lined();
        let spaced = self.spaced();
        if let Some(top) = self.open.last_mut() {
            top.1 = true;
        }
        match (first, lined, spaced) {
            (true, true, _) => w.write_all(b"\n"),
            (false, true, _) => w.write_all(b",\n"),
            (false, false, true) => w.write_all(b", "),
            (false, false, false) => w.write_all(b","),
            (true, false, _) => Ok(()),
        }
    }

    fn close<W: ?Sized + io::Write>(&mut self, w: &mut W, bracket: &[u8]) -> io::Result<()> {
        let lined = self.lined();
        let (_, any) = self.open.pop().unwrap_or((false, false));
        if lined {
            // An empty lined container keeps its blank line, as a join of no lines would.
            w.write_all(if any { b"\n" } else { b"\n\n" })?;
        }
        w.write_all(bracket)
    }
}

impl serde_json::ser::Formatter for LineFormatter {
    fn begin_array<W: ?Sized + io::Write>(&mut self, w: &mut W) -> io::Result<()> {
        self.open.push((false, false));
        w.write_all(b"[")
    }

    fn end_array<W: ?Sized + io::Write>(&mut self, w: &mut W) -> io::Result<()> {
        self.close(w, b"]")
    }

    fn begin_array_value<W: ?Sized + io::Write>(
        &mut self,
        w: &mut W,
        first: bool,
    ) -> io::Result<()> {
        self.entry(w, first)
    }

    fn begin_object<W: ?Sized + io::Write>(&mut self, w: &mut W) -> io::Result<()> {
        self.open.push((true, false));
        w.write_all(b"{")
    }

    fn end_object<W: ?Sized + io::Write>(&mut self, w: &mut W) -> io::Result<()> {
        self.close(w, b"}")
    }

    fn begin_object_key<W: ?Sized + io::Write>(
        &mut self,
        w: &mut W,
        first: bool,
    ) -> io::Result<()> {
        self.entry(w, first)
    }

    fn begin_object_value<W: ?Sized + io::Write>(&mut self, w: &mut W) -> io::Result<()> {
        if self.lined() || self.spaced() {
            w.write_all(b": ")
        } else {
            w.write_all(b":")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_print_at_full_precision() {
        assert_eq!(Cell::Num(f64::NAN).csv(), "");
        assert_eq!(Cell::Num(-0.0).csv(), "0");
        assert_eq!(Cell::Num(0.1).csv(), "0.1");
        assert_eq!(Cell::Key(AxisValue::Str("a,b".into())).csv(), "a,b");
        assert_eq!(serde_json::to_string(&Cell::Num(-0.0)).unwrap(), "0.0");
        assert_eq!(serde_json::to_string(&Cell::Num(f64::NAN)).unwrap(), "null");
        assert_eq!(serde_json::to_string(&Cell::Int(3)).unwrap(), "3");
    }

    #[test]
    fn json_layout() {
        #[derive(Serialize)]
        struct Doc {
            settings: std::collections::BTreeMap<&'static str, Vec<u8>>,
            rows: Vec<std::collections::BTreeMap<&'static str, f64>>,
        }
        let doc = Doc {
            settings: [("a", vec![1, 2]), ("b", vec![])].into_iter().collect(),
            rows: vec![
                [("x", 1.5), ("y", 2.0)].into_iter().collect(),
                [("x", 0.0)].into_iter().collect(),
            ],
        };
        let mut out = Vec::new();
        let mut ser = serde_json::Serializer::with_formatter(&mut out, LineFormatter::default());
        doc.serialize(&mut ser).unwrap();
        assert_eq!(
            String::from_utf8(out).unwrap(),
            "{\n\"settings\": {\"a\":[1,2],\"b\":[]},\n\"rows\": [\n{\"x\": 1.5, \"y\": 2.0},\n{\"x\": 0.0}\n]\n}"
        );
        let empty = Doc {
            settings: Default::default(),
            rows: vec![],
        };
        let mut out = Vec::new();
        let mut ser = serde_json::Serializer::with_formatter(&mut out, LineFormatter::default());
        empty.serialize(&mut ser).unwrap();
        assert_eq!(
            String::from_utf8(out).unwrap(),
            "{\n\"settings\": {},\n\"rows\": [\n\n]\n}"
        );
    }
}
