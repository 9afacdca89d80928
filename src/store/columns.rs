//! Writing the dataset's tables to Parquet with parquet's own column writers instead of
//! its `ArrowWriter`, from *segments*: runs of rows that repeat one value of each of the
//! table's constant columns (run id, axes, test model) beside slices of its per-row
//! columns (episode, return, length).
//!
//! Why: the writer thread's CPU is taken from the trainers on a machine whose every core
//! trains. Through `ArrowWriter` a part was first materialised as a batch — every
//! run-constant value copied once per row into fresh part-sized vectors (page faults
//! included) — and then each primitive column was gathered by row index into a second copy
//! on its way to the encoder, with definition levels computed for columns that have no
//! nulls. On the paper grid those were about half of the writer's CPU. Here each segment's
//! values go to the encoder from a small reused buffer (a constant column) or straight from
//! the record (a per-row column), through the same encoders, statistics, page and
//! row-group limits and compression, with the same Arrow schema in the footer, so a reader
//! sees the same file: same Parquet schema and logical types, same values
//! (`tests/store_columns.rs` reads files of both writers back). [`Segments::to_batch`]
//! builds the same rows as an Arrow batch, for tests and golden files.

use arrow_array::builder::{BooleanBuilder, StringBuilder};
use arrow_array::cast::AsArray;
use arrow_array::types::{Float64Type, UInt32Type, UInt64Type};
use arrow_array::{Array, ArrayRef, Float64Array, RecordBatch, UInt32Array, UInt64Array};
use arrow_schema::{DataType, SchemaRef};
use parquet::arrow::{add_encoded_arrow_schema_to_metadata, ArrowSchemaConverter};
use parquet::column::writer::ColumnWriter;
use parquet::data_type::ByteArray;
use parquet::errors::{ParquetError, Result};
use parquet::file::properties::WriterProperties;
use parquet::file::writer::SerializedFileWriter;
use std::io::Write;
use std::sync::Arc;

/// One value of a constant column.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Cell<'a> {
    U64(u64),
    U32(u32),
    F64(f64),
    Bool(bool),
    Str(&'a str),
}

/// One column's values over one segment's rows.
#[derive(Clone, Copy, Debug)]
pub enum Col<'a> {
    /// The same value in every row.
    Repeat(Cell<'a>),
    /// 0, 1, …, rows − 1 (UInt32): an episode or state index.
    Index,
    U32s(&'a [u32]),
    F64s(&'a [f64]),
    /// Rows `offset .. offset + rows` of an Arrow array (a batch's column).
    Array(&'a dyn Array, usize),
}

/// A table as consecutive segments of rows.
pub struct Segments<'a> {
    schema: SchemaRef,
    /// (rows, one `Col` per schema field).
    segs: Vec<(usize, Vec<Col<'a>>)>,
}

impl<'a> Segments<'a> {
    pub fn new(schema: SchemaRef) -> Self {
        Segments {
            schema,
            segs: Vec::new(),
        }
    }

    /// Append `rows` rows with these columns (one per field, in schema order).
    pub fn push(&mut self, rows: usize, cols: Vec<Col<'a>>) {
        debug_assert_eq!(cols.len(), self.schema.fields().len());
        self.segs.push((rows, cols));
    }

    /// A batch's rows as one segment.
    pub fn of_batch(b: &'a RecordBatch) -> Self {
        let mut s = Segments::new(b.schema());
        let cols = b
            .columns()
            .iter()
            .map(|c| Col::Array(c.as_ref(), 0))
            .collect();
        s.push(b.num_rows(), cols);
        s
    }

    pub fn num_rows(&self) -> usize {
        self.segs.iter().map(|(n, _)| n).sum()
    }

    pub fn schema(&self) -> SchemaRef {
        self.schema.clone()
    }

    /// The same rows as an Arrow batch (tests, golden files): what a reader of the written
    /// file gets.
    pub fn to_batch(&self) -> Result<RecordBatch> {
        self.check()?;
        let rows = self.num_rows();
        let cols = (0..self.schema.fields().len())
            .map(|c| self.column_array(c, rows))
            .collect::<Result<Vec<_>>>()?;
        RecordBatch::try_new(self.schema.clone(), cols)
            .map_err(|e| ParquetError::General(e.to_string()))
    }

    /// Every column non-null and of a supported type, every segment's values fitting it.
    fn check(&self) -> Result<()> {
        let width = self.schema.fields().len();
        if let Some((_, cols)) = self.segs.iter().find(|(_, c)| c.len() != width) {
            return Err(ParquetError::General(format!(
                "a segment has {} columns, the schema {width}",
                cols.len()
            )));
        }
        for (i, f) in self.schema.fields().iter().enumerate() {
            if f.is_nullable() {
                return Err(ParquetError::General(format!(
                    "column {} is nullable; this writer takes non-null columns only",
                    f.name()
                )));
            }
            for (n, cols) in &self.segs {
                check(f.name(), f.data_type(), &cols[i], *n)?;
            }
        }
        Ok(())
    }

    fn column_array(&self, c: usize, rows: usize) -> Result<ArrayRef> {
        let field = &self.schema.fields()[c];
        let bad = |col: &Col| mismatch(field.name(), field.data_type(), col);
        Ok(match field.data_type() {
            DataType::UInt64 => {
                let mut v = Vec::with_capacity(rows);
                for (n, cols) in &self.segs {
                    match cols[c] {
                        Col::Repeat(Cell::U64(x)) => v.resize(v.len() + n, x),
                        Col::Array(a, o) if a.data_type() == &DataType::UInt64 => {
                            v.extend_from_slice(&a.as_primitive::<UInt64Type>().values()[o..o + n])
                        }
                        ref col => return Err(bad(col)),
                    }
                }
                Arc::new(UInt64Array::from(v))
            }
            DataType::UInt32 => {
                let mut v = Vec::with_capacity(rows);
                for (n, cols) in &self.segs {
                    match cols[c] {
                        Col::Repeat(Cell::U32(x)) => v.resize(v.len() + n, x),
                        Col::Index => v.extend(0..*n as u32),
                        Col::U32s(s) if s.len() == *n => v.extend_from_slice(s),
                        Col::Array(a, o) if a.data_type() == &DataType::UInt32 => {
                            v.extend_from_slice(&a.as_primitive::<UInt32Type>().values()[o..o + n])
                        }
                        ref col => return Err(bad(col)),
                    }
                }
                Arc::new(UInt32Array::from(v))
            }
            DataType::Float64 => {
                let mut v = Vec::with_capacity(rows);
                for (n, cols) in &self.segs {
                    match cols[c] {
                        Col::Repeat(Cell::F64(x)) => v.resize(v.len() + n, x),
                        Col::F64s(s) if s.len() == *n => v.extend_from_slice(s),
                        Col::Array(a, o) if a.data_type() == &DataType::Float64 => {
                            v.extend_from_slice(&a.as_primitive::<Float64Type>().values()[o..o + n])
                        }
                        ref col => return Err(bad(col)),
                    }
                }
                Arc::new(Float64Array::from(v))
            }
            DataType::Boolean => {
                let mut b = BooleanBuilder::with_capacity(rows);
                for (n, cols) in &self.segs {
                    match cols[c] {
                        Col::Repeat(Cell::Bool(x)) => b.append_n(*n, x),
                        Col::Array(a, o) if a.data_type() == &DataType::Boolean => {
                            let a = a.as_boolean();
                            (o..o + n).for_each(|i| b.append_value(a.value(i)))
                        }
                        ref col => return Err(bad(col)),
                    }
                }
                Arc::new(b.finish())
            }
            DataType::Utf8 => {
                let mut b = StringBuilder::new();
                for (n, cols) in &self.segs {
                    match cols[c] {
                        Col::Repeat(Cell::Str(s)) => (0..*n).for_each(|_| b.append_value(s)),
                        Col::Array(a, o) if a.data_type() == &DataType::Utf8 => {
                            let a = a.as_string::<i32>();
                            (o..o + n).for_each(|i| b.append_value(a.value(i)))
                        }
                        ref col => return Err(bad(col)),
                    }
                }
                Arc::new(b.finish())
            }
            t => return Err(unsupported(field.name(), t)),
        })
    }

    /// Write the segments as one Parquet file into `w` and return `w`. A row group holds
    /// whole segments, as many as fit in the properties' row count (a segment larger than
    /// that is a row group of its own; one of no rows joins the group before it, so no row
    /// group is empty).
    pub fn write<W: Write + Send>(&self, w: W, mut props: WriterProperties) -> Result<W> {
        self.check()?;
        let descr = ArrowSchemaConverter::new().convert(&self.schema)?;
        add_encoded_arrow_schema_to_metadata(&self.schema, &mut props);
        let max_rows = props.max_row_group_row_count().unwrap_or(usize::MAX).max(1);
        let mut fw = SerializedFileWriter::new(w, descr.root_schema_ptr(), Arc::new(props))?;
        let mut scratch = Scratch::default();
        let mut groups: Vec<&[(usize, Vec<Col<'a>>)]> = Vec::new();
        let (mut start, mut rows) = (0, 0);
        for (i, (n, _)) in self.segs.iter().enumerate() {
            if rows > 0 && *n > 0 && rows + n > max_rows {
                groups.push(&self.segs[start..i]);
                (start, rows) = (i, 0);
            }
            rows += n;
        }
        // A table of no rows has no row group, as `ArrowWriter` writes it.
        if self.num_rows() > 0 {
            groups.push(&self.segs[start..]);
        }
        for group in groups {
            let mut rg = fw.next_row_group()?;
            for c in 0..self.schema.fields().len() {
                let mut cw = rg
                    .next_column()?
                    .ok_or_else(|| ParquetError::General("more columns than the schema".into()))?;
                for (n, cols) in group {
                    write_col(cw.untyped(), &cols[c], *n, &mut scratch)?;
                }
                cw.close()?;
            }
            rg.close()?;
        }
        fw.into_inner()
    }
}

fn unsupported(name: &str, t: &DataType) -> ParquetError {
    ParquetError::General(format!(
        "column {name}: type {t} is not one the dataset writes"
    ))
}

fn mismatch(name: &str, t: &DataType, col: &Col) -> ParquetError {
    ParquetError::General(format!("column {name} ({t}): values {col:?} do not match"))
}

/// Whether `col` can fill `rows` rows of a column of type `t`.
fn check(name: &str, t: &DataType, col: &Col, rows: usize) -> Result<()> {
    let ok = match (t, col) {
        (DataType::UInt64, Col::Repeat(Cell::U64(_)))
        | (DataType::UInt32, Col::Repeat(Cell::U32(_)) | Col::Index)
        | (DataType::Float64, Col::Repeat(Cell::F64(_)))
        | (DataType::Boolean, Col::Repeat(Cell::Bool(_)))
        | (DataType::Utf8, Col::Repeat(Cell::Str(_))) => true,
        (DataType::UInt32, Col::U32s(s)) => s.len() == rows,
        (DataType::Float64, Col::F64s(s)) => s.len() == rows,
        (t, Col::Array(a, o)) => {
            a.data_type() == t
                && a.null_count() == 0
                && o.checked_add(rows).is_some_and(|e| e <= a.len())
        }
        _ => false,
    };
    match t {
        DataType::UInt64
        | DataType::UInt32
        | DataType::Float64
        | DataType::Boolean
        | DataType::Utf8 => {}
        t => return Err(unsupported(name, t)),
    }
    if ok {
        Ok(())
    } else {
        Err(mismatch(name, t, col))
    }
}

/// Buffers a constant column's values are written from, reused across segments.
#[derive(Default)]
struct Scratch {
    i64s: Vec<i64>,
    i32s: Vec<i32>,
    f64s: Vec<f64>,
    bools: Vec<bool>,
    bytes: Vec<ByteArray>,
}

/// Values per `write_batch` from a scratch buffer: small enough to stay in cache, large
/// enough that the per-call cost vanishes.
const CHUNK: usize = 4096;

/// Write `n` copies of `x` in chunks from `buf`.
fn repeated<T: Clone>(
    buf: &mut Vec<T>,
    x: T,
    n: usize,
    mut write: impl FnMut(&[T]) -> Result<usize>,
) -> Result<()> {
    buf.clear();
    buf.resize(n.min(CHUNK), x);
    let mut left = n;
    while left > 0 {
        let k = left.min(CHUNK);
        write(&buf[..k])?;
        left -= k;
    }
    Ok(())
}

/// One segment's rows of one column, as the Parquet physical type `ArrowWriter` maps
/// its Arrow type to (`u64`/`u32` as the same bits in `INT64`/`INT32`, read back as
/// unsigned through the logical type). `col` was [`check`]ed against the column's type.
fn write_col(cw: &mut ColumnWriter<'_>, col: &Col, n: usize, s: &mut Scratch) -> Result<()> {
    match (cw, *col) {
        (ColumnWriter::Int64ColumnWriter(w), Col::Repeat(Cell::U64(x))) => {
            repeated(&mut s.i64s, x as i64, n, |v| w.write_batch(v, None, None))
        }
        (ColumnWriter::Int32ColumnWriter(w), Col::Repeat(Cell::U32(x))) => {
            repeated(&mut s.i32s, x as i32, n, |v| w.write_batch(v, None, None))
        }
        (ColumnWriter::DoubleColumnWriter(w), Col::Repeat(Cell::F64(x))) => {
            repeated(&mut s.f64s, x, n, |v| w.write_batch(v, None, None))
        }
        (ColumnWriter::BoolColumnWriter(w), Col::Repeat(Cell::Bool(x))) => {
            repeated(&mut s.bools, x, n, |v| w.write_batch(v, None, None))
        }
        (ColumnWriter::ByteArrayColumnWriter(w), Col::Repeat(Cell::Str(x))) => {
            // One copy of the string; each row's value shares it.
            let b = ByteArray::from(bytes::Bytes::copy_from_slice(x.as_bytes()));
            repeated(&mut s.bytes, b, n, |v| w.write_batch(v, None, None))
        }
        (ColumnWriter::Int32ColumnWriter(w), Col::Index) => {
            for lo in (0..n).step_by(CHUNK) {
                s.i32s.clear();
                s.i32s
                    .extend((lo..n.min(lo + CHUNK)).map(|i| i as u32 as i32));
                w.write_batch(&s.i32s, None, None)?;
            }
            Ok(())
        }
        (ColumnWriter::Int32ColumnWriter(w), Col::U32s(v)) => {
            for c in v.chunks(CHUNK) {
                s.i32s.clear();
                s.i32s.extend(c.iter().map(|&x| x as i32));
                w.write_batch(&s.i32s, None, None)?;
            }
            Ok(())
        }
        (ColumnWriter::DoubleColumnWriter(w), Col::F64s(v)) => {
            w.write_batch(v, None, None).map(drop)
        }
        (cw, Col::Array(a, o)) => write_array(cw, &a.slice(o, n)),
        (_, col) => Err(ParquetError::General(format!(
            "values {col:?} do not match their column"
        ))),
    }
}

/// An Arrow array's values (non-null, [`check`]ed) into its column.
fn write_array(cw: &mut ColumnWriter<'_>, a: &ArrayRef) -> Result<()> {
    match cw {
        ColumnWriter::Int64ColumnWriter(w) => {
            let v = a.as_primitive::<UInt64Type>().values();
            w.write_batch(v.inner().typed_data::<i64>(), None, None)?;
        }
        ColumnWriter::Int32ColumnWriter(w) => {
            let v = a.as_primitive::<UInt32Type>().values();
            w.write_batch(v.inner().typed_data::<i32>(), None, None)?;
        }
        ColumnWriter::DoubleColumnWriter(w) => {
            w.write_batch(a.as_primitive::<Float64Type>().values(), None, None)?;
        }
        ColumnWriter::BoolColumnWriter(w) => {
            let v: Vec<bool> = a.as_boolean().values().iter().collect();
            w.write_batch(&v, None, None)?;
        }
        ColumnWriter::ByteArrayColumnWriter(w) => {
            // One copy of the string bytes; each value is a slice of it.
            let s = a.as_string::<i32>();
            let offsets = s.value_offsets();
            let (lo, hi) = (offsets[0] as usize, offsets[offsets.len() - 1] as usize);
            let bytes = bytes::Bytes::copy_from_slice(&s.value_data()[lo..hi]);
            let v: Vec<ByteArray> = offsets
                .windows(2)
                .map(|o| ByteArray::from(bytes.slice(o[0] as usize - lo..o[1] as usize - lo)))
                .collect();
            w.write_batch(&v, None, None)?;
        }
        _ => {
            return Err(ParquetError::General(format!(
                "type {} does not match its column",
                a.data_type()
            )))
        }
    }
    Ok(())
}
