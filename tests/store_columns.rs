//! `store::columns`, the part writer: a file it writes reads back as exactly
//! `Segments::to_batch`, with the Parquet schema, footer metadata, encodings and statistics
//! that parquet's `ArrowWriter` gives the same batch under the same properties; row groups
//! hold whole segments within the row limit; values that do not fit their column are an
//! error, not a different file.

use arrow_array::{Array, ArrayRef, BooleanArray, RecordBatch, StringArray, UInt32Array};
use arrow_schema::{DataType, Field, Schema, SchemaRef};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::metadata::ParquetMetaData;
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use proptest::prelude::*;
use rsem::store::columns::{Cell, Col, Segments};
use std::sync::Arc;

const TYPES: [DataType; 5] = [
    DataType::UInt64,
    DataType::UInt32,
    DataType::Float64,
    DataType::Boolean,
    DataType::Utf8,
];

fn props(dict: bool, stats: bool, max_rows: usize) -> WriterProperties {
    WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(-5).unwrap()))
        .set_dictionary_enabled(dict)
        .set_statistics_enabled(if stats {
            EnabledStatistics::Page
        } else {
            EnabledStatistics::None
        })
        .set_max_row_group_row_count(Some(max_rows))
        .set_key_value_metadata(Some(vec![KeyValue::new("k".into(), "v".to_string())]))
        .build()
}

fn read(bytes: Vec<u8>) -> (SchemaRef, Vec<RecordBatch>, Arc<ParquetMetaData>) {
    let b = ParquetRecordBatchReaderBuilder::try_new(bytes::Bytes::from(bytes)).unwrap();
    let (schema, meta) = (b.schema().clone(), b.metadata().clone());
    let batches = b.build().unwrap().map(|r| r.unwrap()).collect();
    (schema, batches, meta)
}

/// The batches as one (arrow-select, not the code under test).
fn concat(schema: &SchemaRef, bs: &[RecordBatch]) -> RecordBatch {
    arrow_select::concat::concat_batches(schema, bs).unwrap()
}

/// One segment column of type `t` over `n` rows, from a seed: any variant that fits.
fn col_for<'a>(t: &DataType, n: usize, k: u64, owned: &'a Owned) -> Col<'a> {
    match (t, k % 3) {
        (DataType::UInt64, 0) => Col::Repeat(Cell::U64(k.wrapping_mul(0x9e37_79b9_7f4a_7c15))),
        (DataType::UInt64, _) => Col::Array(owned.u64s.as_ref(), (k as usize) % 8),
        (DataType::UInt32, 0) => Col::Repeat(Cell::U32((k as u32).wrapping_mul(2_654_435_761))),
        (DataType::UInt32, 1) => Col::Index,
        (DataType::UInt32, _) => Col::U32s(&owned.u32s[..n]),
        (DataType::Float64, 0) => Col::Repeat(Cell::F64(
            [-0.0, 1.5, f64::INFINITY, -1e300][k as usize % 4],
        )),
        (DataType::Float64, 1) => Col::F64s(&owned.f64s[..n]),
        (DataType::Float64, _) => Col::Array(owned.f64a.as_ref(), (k as usize) % 8),
        (DataType::Boolean, 0) => Col::Repeat(Cell::Bool(k.is_multiple_of(2))),
        (DataType::Boolean, _) => Col::Array(owned.bools.as_ref(), (k as usize) % 8),
        (DataType::Utf8, 0) => Col::Repeat(Cell::Str(["", "critic", "ünïcode"][k as usize % 3])),
        (DataType::Utf8, _) => Col::Array(owned.strs.as_ref(), (k as usize) % 8),
        _ => unreachable!(),
    }
}

/// Source arrays of 64 + 8 rows for `Col::Array` and the slice variants.
struct Owned {
    u64s: ArrayRef,
    u32s: Vec<u32>,
    f64s: Vec<f64>,
    f64a: ArrayRef,
    bools: ArrayRef,
    strs: ArrayRef,
}

fn owned(seed: u64) -> Owned {
    let n = 72u64;
    let x = |i: u64| seed.wrapping_add(i).wrapping_mul(0x2545_f491_4f6c_dd1d);
    Owned {
        u64s: Arc::new(arrow_array::UInt64Array::from_iter_values((0..n).map(x))),
        u32s: (0..n)
            .map(|i| {
                if i.is_multiple_of(5) {
                    u32::MAX
                } else {
                    (x(i) >> 40) as u32
                }
            })
            .collect(),
        f64s: (0..n).map(|i| (x(i) % 1000) as f64 / 7.0 - 50.0).collect(),
        f64a: Arc::new(arrow_array::Float64Array::from_iter_values(
            (0..n).map(|i| f64::from_bits(x(i) & 0x7fef_ffff_ffff_ffff)),
        )),
        bools: Arc::new(BooleanArray::from_iter((0..n).map(|i| Some(x(i) % 3 == 0)))),
        strs: Arc::new(StringArray::from_iter_values(
            (0..n).map(|i| "abcdefgh"[..(x(i) % 9) as usize].to_string()),
        )),
    }
}

fn schema_of(types: &[usize]) -> SchemaRef {
    Arc::new(Schema::new(
        types
            .iter()
            .enumerate()
            .map(|(i, &t)| Field::new(format!("c{i}"), TYPES[t].clone(), false))
            .collect::<Vec<_>>(),
    ))
}

/// Column chunk facts a reader could tell apart, per row group and column.
fn chunk_facts(m: &ParquetMetaData) -> Vec<String> {
    let mut out = Vec::new();
    for rg in m.row_groups() {
        for c in rg.columns() {
            out.push(format!(
                "{} {:?} {:?} {:?} values={} dict_page={}",
                c.column_path(),
                c.compression(),
                c.encodings().collect::<Vec<_>>(),
                c.statistics(),
                c.num_values(),
                c.dictionary_page_offset().is_some()
            ));
        }
    }
    out
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn a_written_file_reads_back_as_to_batch_and_matches_arrow_writer(
        types in prop::collection::vec(0usize..5, 1..7),
        rows in prop::collection::vec(0usize..=64, 0..7),
        seed in any::<u64>(),
        dict in any::<bool>(),
        stats in any::<bool>(),
        max_rows in 1usize..200,
    ) {
        let schema = schema_of(&types);
        let o = owned(seed);
        let mut seg = Segments::new(schema.clone());
        for (s, &n) in rows.iter().enumerate() {
            let cols = types
                .iter()
                .enumerate()
                .map(|(c, &t)| col_for(&TYPES[t], n, seed ^ (s * 7 + c) as u64, &o))
                .collect();
            seg.push(n, cols);
        }
        let want = seg.to_batch().unwrap();
        prop_assert_eq!(want.num_rows(), rows.iter().sum::<usize>());

        let mine = seg.write(Vec::new(), props(dict, stats, max_rows)).unwrap();
        let (s1, b1, m1) = read(mine);
        prop_assert_eq!(s1.fields(), schema.fields());
        prop_assert_eq!(s1.metadata().get("k").map(String::as_str), Some("v"));
        prop_assert_eq!(concat(&schema, &b1), want.clone());

        // Row groups are whole segments within the limit (a larger segment alone), none
        // empty.
        let mut bounds = vec![0usize];
        for &n in &rows {
            bounds.push(bounds.last().unwrap() + n);
        }
        let mut at = 0;
        for rg in m1.row_groups() {
            let n = rg.num_rows() as usize;
            at += n;
            prop_assert!(bounds.contains(&at), "row group ends inside a segment");
            prop_assert!(n <= max_rows || rows.contains(&n));
            prop_assert!(n > 0, "an empty row group");
        }
        prop_assert_eq!(at, want.num_rows());

        // Under a limit no part reaches, one row group each: the files must agree on
        // everything a reader sees, chunk by chunk.
        let theirs = {
            let mut w = ArrowWriter::try_new(Vec::new(), schema.clone(), Some(props(dict, stats, 1 << 20))).unwrap();
            w.write(&want).unwrap();
            w.into_inner().unwrap()
        };
        let (s2, b2, m2) = read(theirs);
        let (s3, b3, m3) = read(seg.write(Vec::new(), props(dict, stats, 1 << 20)).unwrap());
        prop_assert_eq!(&s2, &s3);
        prop_assert_eq!(concat(&schema, &b2), concat(&schema, &b3));
        prop_assert_eq!(m2.file_metadata().schema_descr().root_schema(), m3.file_metadata().schema_descr().root_schema());
        prop_assert_eq!(m2.file_metadata().key_value_metadata(), m3.file_metadata().key_value_metadata());
        prop_assert_eq!(chunk_facts(&m2), chunk_facts(&m3));
    }
}

#[test]
fn values_that_do_not_fit_their_column_are_errors() {
    let schema = Arc::new(Schema::new(vec![Field::new("x", DataType::UInt32, false)]));
    let p = || props(true, true, 100);
    let short = [1u32, 2];
    let f64s = [1.0f64; 3];
    let u64a: ArrayRef = Arc::new(arrow_array::UInt64Array::from(vec![1u64, 2, 3]));
    let u32a: ArrayRef = Arc::new(UInt32Array::from(vec![1u32, 2, 3]));
    for (what, col) in [
        ("a u64 in a u32 column", Col::Repeat(Cell::U64(1))),
        ("a string in a u32 column", Col::Repeat(Cell::Str("a"))),
        ("2 values for 3 rows", Col::U32s(&short)),
        ("f64 values in a u32 column", Col::F64s(&f64s)),
        ("a u64 array in a u32 column", Col::Array(u64a.as_ref(), 0)),
        (
            "an array too short from its offset",
            Col::Array(u32a.as_ref(), 1),
        ),
    ] {
        let mut s = Segments::new(schema.clone());
        s.push(3, vec![col]);
        assert!(s.write(Vec::new(), p()).is_err(), "{what}: written");
        assert!(s.to_batch().is_err(), "{what}: batched");
    }
    let nullable = Arc::new(Schema::new(vec![Field::new("x", DataType::UInt32, true)]));
    let mut s = Segments::new(nullable);
    s.push(1, vec![Col::Index]);
    assert!(
        s.write(Vec::new(), p()).is_err(),
        "a nullable column: written"
    );
    let odd = Arc::new(Schema::new(vec![Field::new("x", DataType::Int16, false)]));
    let with_nulls: ArrayRef = Arc::new(UInt32Array::from(vec![Some(1), None]));
    let mut s = Segments::new(odd);
    s.push(0, vec![Col::Index]);
    assert!(
        s.write(Vec::new(), p()).is_err(),
        "an Int16 column: written"
    );
    let mut s = Segments::new(schema);
    s.push(2, vec![Col::Array(with_nulls.as_ref(), 0)]);
    assert!(
        s.write(Vec::new(), p()).is_err(),
        "an array with nulls: written"
    );
    assert_eq!(with_nulls.null_count(), 1);
}

/// Segments of no rows never make a row group of their own: at the start, after a segment
/// larger than the limit, and at the end (rare in the proptest's draws, so pinned here).
#[test]
fn no_row_group_is_empty() {
    let schema = Arc::new(Schema::new(vec![Field::new("i", DataType::UInt32, false)]));
    for (rows, groups) in [
        (vec![0usize, 30, 0, 5, 0], vec![30usize, 5]),
        (vec![40, 0, 0], vec![40]),
        (vec![0, 0, 3, 4, 0, 9], vec![7, 9]),
        (vec![0, 0], vec![]),
    ] {
        let mut s = Segments::new(schema.clone());
        for &n in &rows {
            s.push(n, vec![Col::Index]);
        }
        let (_, batches, meta) = read(s.write(Vec::new(), props(false, true, 10)).unwrap());
        let got: Vec<usize> = meta
            .row_groups()
            .iter()
            .map(|g| g.num_rows() as usize)
            .collect();
        assert_eq!(got, groups, "segments {rows:?}");
        let want = s.to_batch().unwrap();
        assert_eq!(concat(&schema, &batches).columns(), want.columns());
    }
}
