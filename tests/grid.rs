//! Grid parsing: the Cartesian product in a stable order, and every bad input rejected
//! with the file, line, column, key and value.

use rsem::grid::{parse_shard, Grid, Value};

fn err(yaml: &str) -> String {
    Grid::parse(yaml, "g.yaml").unwrap_err().to_string()
}

#[test]
fn paper_grid_is_the_papers_sweep() {
    let g = Grid::paper();
    assert_eq!(g.name, "paper");
    assert_eq!(g.n_runs(), 300);
    assert_eq!(g.axis_names(), vec!["beta", "seed"]);
    let runs: Vec<_> = g.runs().collect();
    assert_eq!(runs[0].config.beta, -0.01);
    assert_eq!(runs[0].config.seed, 0);
    assert_eq!(runs[99].config.seed, 99);
    assert_eq!(runs[100].config.beta, 0.0);
    assert_eq!(runs[299].config.beta, 0.01);
    assert_eq!(runs[0].config.max_steps, 200);
    assert_eq!(runs[0].config.train_episodes, 1000);
    assert_eq!(runs[0].config.test_episodes, 500);
}

#[test]
fn product_order_is_file_order_with_seeds_innermost() {
    let g = Grid::parse(
        "name: t\ngrid:\n  baseline: [none, standardize]\n  beta: [0.0, 0.5]\n  seeds: [7, 9]\n",
        "t.yaml",
    )
    .unwrap();
    assert_eq!(g.n_runs(), 8);
    assert_eq!(g.axis_names(), vec!["beta", "seed", "baseline"]);
    let r: Vec<(String, f64, u64)> = g
        .runs()
        .map(|r| {
            (
                format!("{:?}", r.config.baseline),
                r.config.beta,
                r.config.seed,
            )
        })
        .collect();
    assert_eq!(r[0], ("None".into(), 0.0, 7));
    assert_eq!(r[1], ("None".into(), 0.0, 9));
    assert_eq!(r[2], ("None".into(), 0.5, 7));
    assert_eq!(r[4], ("Standardize".into(), 0.0, 7));
    assert_eq!(g.run(5).axis_values[2], Value::Str("standardize".into()));
    for (i, run) in g.runs().enumerate() {
        assert_eq!(run.run_id, i as u64);
    }
}

#[test]
fn seeds_forms() {
    let g = Grid::parse("name: t\ngrid:\n  seeds: {start: 10, end: 13}\n", "t").unwrap();
    assert_eq!(g.seeds, vec![10, 11, 12]);
    let g = Grid::parse("name: t\ngrid:\n  seeds: 3\n", "t").unwrap();
    assert_eq!(g.seeds, vec![0, 1, 2]);
    let g = Grid::parse("name: t\ngrid:\n  seeds: [5, 1]\n", "t").unwrap();
    assert_eq!(g.seeds, vec![5, 1]);
}

#[test]
fn config_and_test_blocks_apply() {
    let g = Grid::parse(
        "name: t\nconfig:\n  lr: 0.05\n  normalize: true\n  length: 0.6\ntest:\n  episodes: 7\n  greedy: true\n  models: [{length: 0.3}, {masspole: 0.2}]\n",
        "t",
    )
    .unwrap();
    assert_eq!(g.base.lr, 0.05);
    assert!(g.base.normalize);
    assert_eq!(g.base.train_model.length, 0.6);
    assert_eq!(g.base.test_episodes, 7);
    assert!(g.base.test_greedy);
    assert_eq!(g.base.test_models.len(), 2);
    assert_eq!(g.base.test_models[0].length, 0.3);
    assert_eq!(g.base.test_models[1].masspole, 0.2);
    assert_eq!(g.base.test_models[1].length, 0.5);
}

#[test]
fn resolved_yaml_round_trips_deterministically() {
    let g = Grid::paper();
    let y = g.resolved_yaml();
    assert_eq!(y, Grid::paper().resolved_yaml());
    let back: Grid = serde_norway::from_str(&y).unwrap();
    assert_eq!(back, g);
}

#[test]
fn unknown_key_names_file_line_column_and_key() {
    let e = err("name: t\nconfig:\n  lr: 0.1\n  learning_rate: 0.1\n");
    assert!(e.starts_with("g.yaml:4:"), "{e}");
    assert!(e.contains("unknown key `learning_rate`"), "{e}");
    let e = err("name: t\ngrid:\n  betas: [1, 2]\n");
    assert!(e.starts_with("g.yaml:3:"), "{e}");
    assert!(e.contains("`betas`"), "{e}");
    let e = err("name: t\nfoo: 1\n");
    assert!(e.starts_with("g.yaml:2:"), "{e}");
    assert!(e.contains("foo"), "{e}");
}

#[test]
fn wrong_types_are_rejected_with_position() {
    let e = err("name: t\nconfig:\n  hidden: sixteen\n");
    assert!(e.starts_with("g.yaml:3:11"), "{e}");
    assert!(e.contains("hidden") && e.contains("sixteen"), "{e}");
    let e = err("name: t\nconfig:\n  normalize: 3\n");
    assert!(e.starts_with("g.yaml:3:"), "{e}");
    assert!(e.contains("normalize"), "{e}");
    let e = err("name: t\nconfig:\n  baseline: mean\n");
    assert!(
        e.contains("baseline") && e.contains("mean") && e.contains("standardize"),
        "{e}"
    );
    let e = err("name: t\nconfig:\n  hidden: -4\n");
    assert!(e.starts_with("g.yaml:3:") && e.contains("-4"), "{e}");
    let e = err("name: t\ngrid:\n  beta: 0.5\n");
    assert!(e.starts_with("g.yaml:3:") && e.contains("beta"), "{e}");
}

#[test]
fn bad_values_are_rejected_with_position_key_and_value() {
    for (yaml, line, key, val) in [
        ("name: t\ngrid:\n  beta: [0.0, .nan]\n", 3, "beta", "NaN"),
        ("name: t\ngrid:\n  beta: [0.0, .inf]\n", 3, "beta", "inf"),
        (
            "name: t\nconfig:\n  train_episodes: 0\n",
            3,
            "train_episodes",
            "0",
        ),
        ("name: t\nconfig:\n  hidden: 0\n", 3, "hidden", "0"),
        ("name: t\nconfig:\n  gamma: 1.5\n", 3, "gamma", "1.5"),
        ("name: t\nconfig:\n  gamma: 0\n", 3, "gamma", "0"),
        (
            "name: t\nconfig:\n  episodes_per_iter: 0\n",
            3,
            "episodes_per_iter",
            "0",
        ),
        ("name: t\ngrid:\n  m_steps: [1, 0]\n", 3, "m_steps", "0"),
        ("name: t\ntest:\n  episodes: 0\n", 0, "episodes", "0"),
    ] {
        let e = err(yaml);
        if line > 0 {
            assert!(e.starts_with(&format!("g.yaml:{line}:")), "{yaml:?}: {e}");
        }
        assert!(e.contains(key), "{yaml:?}: {e}");
        assert!(e.contains(val), "{yaml:?}: {e}");
    }
}

#[test]
fn empty_and_duplicate_axes_are_rejected() {
    let e = err("name: t\ngrid:\n  beta: []\n");
    assert!(e.starts_with("g.yaml:3:") && e.contains("empty"), "{e}");
    let e = err("name: t\ngrid:\n  beta: [0.1, 0.2, 0.1]\n");
    assert!(
        e.starts_with("g.yaml:3:") && e.contains("duplicate value 0.1"),
        "{e}"
    );
    let e = err("name: t\ngrid:\n  seeds: [1, 1]\n");
    assert!(e.contains("duplicate value 1"), "{e}");
    let e = err("name: t\ngrid:\n  seeds: 0\n");
    assert!(e.contains("seeds"), "{e}");
    let e = err("name: t\ngrid:\n  seeds: []\n");
    assert!(e.contains("seeds") && e.contains("empty"), "{e}");
}

#[test]
fn cross_key_checks_name_the_run() {
    let e = err("name: t\nconfig:\n  train_episodes: 10\ngrid:\n  episodes_per_iter: [1, 3]\n");
    assert!(
        e.contains("train_episodes") && e.contains("episodes_per_iter=3"),
        "{e}"
    );
}

#[test]
fn shard_syntax() {
    assert_eq!(parse_shard("0/4"), Ok((0, 4)));
    assert_eq!(parse_shard("3/4"), Ok((3, 4)));
    assert!(parse_shard("4/4").is_err());
    assert!(parse_shard("1/0").is_err());
    assert!(parse_shard("x").is_err());
}
