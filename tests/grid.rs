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

const VARIANTS: &str = "name: v
config:
  train_episodes: 16
grid:
  beta: [0.0, 0.1]
  seeds: 2
variants:
  - {baseline: none, episodes_per_iter: 1}
  - {baseline: critic, episodes_per_iter: 1}
  - {baseline: batch_mean, episodes_per_iter: 8}
";

#[test]
fn variants_are_the_outermost_factor_and_their_keys_become_axes() {
    let g = Grid::parse(VARIANTS, "v.yaml").unwrap();
    assert_eq!(g.n_runs(), 12);
    assert_eq!(
        g.axis_names(),
        vec!["beta", "seed", "baseline", "episodes_per_iter"]
    );
    let r: Vec<(String, u32, f64, u64)> = g
        .runs()
        .map(|r| {
            (
                format!("{:?}", r.config.baseline),
                r.config.episodes_per_iter,
                r.config.beta,
                r.config.seed,
            )
        })
        .collect();
    assert_eq!(r[0], ("None".into(), 1, 0.0, 0));
    assert_eq!(r[1], ("None".into(), 1, 0.0, 1));
    assert_eq!(r[2], ("None".into(), 1, 0.1, 0));
    assert_eq!(r[4], ("Critic".into(), 1, 0.0, 0));
    assert_eq!(r[11], ("BatchMean".into(), 8, 0.1, 1));
    let last = g.run(11);
    assert_eq!(
        last.axis_values[2..],
        [Value::Str("batch_mean".into()), Value::U32(8)]
    );
    // Every run's other keys are the base configuration's.
    assert!(g.runs().all(|r| r.config.train_episodes == 16));
}

#[test]
fn a_grid_without_variants_resolves_as_before() {
    let y = Grid::paper().resolved_yaml();
    assert!(!y.contains("variants"), "{y}");
    assert!(!y.contains("convention"), "{y}");
}

#[test]
fn variants_and_conventions_round_trip_through_the_resolved_grid() {
    let text = format!(
        "{VARIANTS}test:\n  models: [{{length: 0.5}}, {{length: 0.3, convention: length_only}}]\n"
    );
    let g = Grid::parse(&text, "v.yaml").unwrap();
    let y = g.resolved_yaml();
    let again = Grid::parse(&y, "grid.yaml").unwrap();
    assert_eq!(again, g);
    assert_eq!(again.resolved_yaml(), y);
    let back: Grid = serde_norway::from_str(&y).unwrap();
    assert_eq!(back, g);
    assert_eq!(
        g.base.test_models[1].convention,
        rsem::cartpole::Convention::LengthOnly
    );
}

#[test]
fn bad_variants_are_refused_at_their_position() {
    let base = "name: t\ngrid:\n  beta: [0.0]\nvariants:\n";
    for (body, loc, needle) in [
        (
            "  - {baseline: none}\n  - {hidden: 8}\n",
            "g.yaml:6:",
            "every variant sets the same keys",
        ),
        (
            "  - {baseline: none}\n  - {baseline: none}\n",
            "g.yaml:6:",
            "duplicate of `variants[0]`",
        ),
        (
            "  - {hidden: 8, beta: 0.0}\n  - {hidden: 8, beta: -0.0}\n",
            "g.yaml:6:",
            "duplicate of `variants[0]`",
        ),
        (
            "  - {baseline: none}\n  - {baselin: critic}\n",
            "g.yaml:6:",
            "unknown key `baselin`",
        ),
        (
            "  - {baseline: none}\n  - {baseline: bogus}\n",
            "g.yaml:6:",
            "bogus",
        ),
        ("  - {}\n", "g.yaml:5:", "empty variant"),
        ("  []\n", "g.yaml:5:", "empty list"),
        (
            "  - {hidden: 8, hidden: 4}\n",
            "g.yaml:5:",
            "duplicate key `hidden`",
        ),
    ] {
        let e = err(&format!("{base}{body}"));
        assert!(e.starts_with(loc), "{body:?}: {e}");
        assert!(e.contains(needle), "{body:?}: {e}");
    }
    // A variant key is neither a grid axis nor a `config:` key.
    let e = err("name: t\ngrid:\n  hidden: [4, 8]\nvariants:\n  - {hidden: 16}\n");
    assert!(
        e.starts_with("g.yaml:3:") && e.contains("both a grid axis and a variant key"),
        "{e}"
    );
    let e = err("name: t\nconfig:\n  hidden: 4\nvariants:\n  - {hidden: 16}\n");
    assert!(
        e.starts_with("g.yaml:3:") && e.contains("leave it out of `config`"),
        "{e}"
    );
}

#[test]
fn a_cross_key_check_blames_the_variant_that_set_the_key() {
    // 16 episodes are not a multiple of N = 3: variants[1]'s episodes_per_iter, line 7.
    let e = err("name: t\nconfig:\n  train_episodes: 16\nvariants:\n  - {baseline: none, episodes_per_iter: 1}\n  - {baseline: batch_mean, \n     episodes_per_iter: 3}\n");
    assert!(e.starts_with("g.yaml:7:"), "{e}");
    assert!(e.contains("episodes_per_iter=3"), "{e}");
}

#[test]
fn variants_count_towards_the_run_limit() {
    let mut text = String::from("name: t\ngrid:\n  seeds: 5000000\nvariants:\n");
    for h in 1..=3 {
        text.push_str(&format!("  - {{hidden: {h}}}\n"));
    }
    let e = err(&text);
    assert!(e.contains("more than 10000000 runs"), "{e}");
}

#[test]
fn test_model_conventions_are_validated() {
    let g = Grid::parse(
        "name: t\ntest:\n  models: [{length: 0.5}, {length: 0.3, convention: length_only}, {length: 0.3}]\n",
        "t.yaml",
    )
    .unwrap();
    let m = &g.base.test_models;
    assert_eq!(m[1].polemass_length(), 0.1 * 0.5);
    assert_eq!(m[2].polemass_length(), 0.1 * 0.3);
    let e = err("name: t\ntest:\n  models:\n    - {length: 0.3, convention: lengthonly}\n");
    assert!(e.starts_with("g.yaml:4:"), "{e}");
    assert!(e.contains("convention") && e.contains("lengthonly"), "{e}");
    // length_only at the constructed length is the nominal model itself.
    let e =
        err("name: t\ntest:\n  models: [{length: 0.5}, {length: 0.5, convention: length_only}]\n");
    assert!(
        e.starts_with("g.yaml:3:") && e.contains("duplicate model"),
        "{e}"
    );
    // Only test models take a convention; `convention` is not a config key.
    let e = err("name: t\nconfig:\n  convention: length_only\n");
    assert!(
        e.starts_with("g.yaml:3:") && e.contains("unknown key `convention`"),
        "{e}"
    );
}
