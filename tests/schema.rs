//! Golden file for the dataset's schemas (`tests/golden/schema.txt`): a change of a column
//! name, type or order is a change of the dataset contract and must be deliberate.
//! Regenerate with `RSEM_BLESS=1 cargo test --release --test schema`.

use rsem::grid::Grid;
use rsem::store::schema::{policy_schema, runs_schema, test_returns_schema, train_curves_schema};

fn describe(title: &str, s: &arrow_schema::Schema) -> String {
    let mut out = format!("[{title}]\n");
    for f in s.fields() {
        out.push_str(&format!("{} {}\n", f.name(), f.data_type()));
    }
    out
}

#[test]
fn schemas_match_golden_file() {
    let paper = Grid::paper();
    let wide = Grid::parse(
        "name: wide\ngrid:\n  baseline: [none, standardize]\n  hidden: [8, 16]\n  normalize: [false, true]\n  lr: [0.01, 0.02]\n  seeds: 2\n",
        "wide.yaml",
    )
    .unwrap();
    let variants = Grid::parse(
        "name: v\ngrid:\n  beta: [0.0, 0.1]\nvariants:\n  - {baseline: none, episodes_per_iter: 1}\n  - {baseline: batch_mean, episodes_per_iter: 2}\ntest:\n  models: [{length: 0.5}, {length: 0.7, convention: length_only}]\n",
        "v.yaml",
    )
    .unwrap();
    let text = [
        describe("test_returns (paper grid)", &test_returns_schema(&paper)),
        describe("train_curves (paper grid)", &train_curves_schema(&paper)),
        describe(
            "test_returns (grid with baseline, hidden, normalize, lr axes)",
            &test_returns_schema(&wide),
        ),
        describe(
            "test_returns (variants setting baseline, episodes_per_iter; a length_only model)",
            &test_returns_schema(&variants),
        ),
        describe("runs", &runs_schema()),
        describe(
            "policy (risky_chain grid with a baseline axis)",
            &policy_schema(
                &Grid::parse(
                    "name: c\nconfig:\n  env: risky_chain\ngrid:\n  baseline: [none, critic]\n",
                    "c.yaml",
                )
                .unwrap(),
            ),
        ),
    ]
    .join("\n");
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/golden/schema.txt");
    if std::env::var_os("RSEM_BLESS").is_some() {
        std::fs::write(path, &text).unwrap();
    }
    let golden =
        std::fs::read_to_string(path).expect("golden file exists (RSEM_BLESS=1 to create)");
    assert_eq!(
        text, golden,
        "schema changed; if deliberate, rerun with RSEM_BLESS=1 and update the README"
    );
}
