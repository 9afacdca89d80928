#!/usr/bin/env python3
"""compare_datasets.py DIR1 DIR2 — are two rsem datasets the same, row for row?

Loads test_returns, train_curves and runs (without the timing column `wall_s`) from both
directories, sorts each table by all its columns and asserts equality. Only the part files
listed in DIR/manifest/*.json (the commit records) are read; a part file with no manifest
entry (an orphan left by a crash between renames) is reported as a mismatch, because
readers that glob DIR/TABLE/*.parquet would see it. If DIR/runs.parquet exists (the dataset
is complete), it must hold the same rows as DIR/runs/*.parquet.

Exit status: 0 equal; 1 different (a diff summary is printed); 2 usage / unreadable input.
"""

import json
import sys
from pathlib import Path

try:
    import polars as pl
except ImportError:  # pragma: no cover
    print("compare_datasets.py: polars is not installed (pip install -r experiments/requirements.txt)",
          file=sys.stderr)
    sys.exit(2)

TABLES = ("test_returns", "train_curves", "runs")
DROP = {"runs": ["wall_s"]}
MAX_EXAMPLES = 5


def manifest_parts(d: Path) -> list[str]:
    mdir = d / "manifest"
    if not mdir.is_dir():
        return []
    return sorted(json.loads(p.read_text())["part"] for p in mdir.glob("*.json"))


def canonical(df: pl.DataFrame, table: str) -> pl.DataFrame:
    df = df.drop([c for c in DROP.get(table, []) if c in df.columns])
    return df.sort(df.columns, nulls_last=True, maintain_order=True)


def load(d: Path, table: str, parts: list[str]) -> pl.DataFrame:
    files = [d / table / f"{p}.parquet" for p in parts]
    missing = [str(f) for f in files if not f.exists()]
    if missing:
        raise FileNotFoundError(f"manifest lists parts that do not exist: {missing[:3]}")
    if not files:
        return pl.DataFrame()
    return canonical(pl.concat([pl.read_parquet(f) for f in files], how="vertical"), table)


def diff_summary(name: str, a: pl.DataFrame, b: pl.DataFrame, la: str, lb: str) -> list[str]:
    out = [f"{name}: {la} has {a.height} rows x {a.width} cols, {lb} has {b.height} rows x {b.width} cols"]
    if a.schema != b.schema:
        sa, sb = dict(a.schema), dict(b.schema)
        for c in sorted(set(sa) | set(sb)):
            if sa.get(c) != sb.get(c):
                out.append(f"  column {c!r}: {la} {sa.get(c)} vs {lb} {sb.get(c)}")
        if list(sa) != list(sb) and set(sa) == set(sb):
            out.append(f"  column order differs: {list(sa)} vs {list(sb)}")
        return out
    if a.height == b.height:
        bad = [c for c in a.columns if not a[c].equals(b[c])]
        if bad:
            n = a.height - a.select(pl.all_horizontal([pl.col(c).eq_missing(b[c]) for c in a.columns])).to_series().sum()
            out.append(f"  after sorting, {n} rows differ; columns with differences: {bad}")
    only_a = a.join(b, on=a.columns, how="anti", nulls_equal=True)
    only_b = b.join(a, on=a.columns, how="anti", nulls_equal=True)
    for lab, extra in ((la, only_a), (lb, only_b)):
        if extra.height:
            ids = ""
            if "run_id" in extra.columns:
                u = extra["run_id"].unique().sort()
                ids = f" (run_ids {u.head(10).to_list()}{' ...' if u.len() > 10 else ''})"
            out.append(f"  {extra.height} rows only in {lab}{ids}, e.g.:")
            for row in extra.head(3).iter_rows(named=True):
                text = ", ".join(f"{k}={v}" for k, v in row.items())
                out.append(f"    {text[:240]}{'...' if len(text) > 240 else ''}")
    if "run_id" in a.columns:
        ca = a.group_by("run_id").len().rename({"len": "n1"})
        cb = b.group_by("run_id").len().rename({"len": "n2"})
        j = ca.join(cb, on="run_id", how="full", coalesce=True).fill_null(0).filter(pl.col("n1") != pl.col("n2"))
        if j.height:
            out.append(f"  {j.height} run_ids have different row counts ({la} n1, {lb} n2), e.g. "
                       f"{j.sort('run_id').head(MAX_EXAMPLES).rows()}")
    return out


def main() -> int:
    if len(sys.argv) != 3:
        print(__doc__.strip().splitlines()[0], file=sys.stderr)
        return 2
    d1, d2 = Path(sys.argv[1]), Path(sys.argv[2])
    problems: list[str] = []
    summary: list[str] = []
    parts = {}
    for d in (d1, d2):
        if not (d / "grid.yaml").exists():
            print(f"compare_datasets.py: {d} is not an rsem dataset (no grid.yaml)", file=sys.stderr)
            return 2
        parts[d] = manifest_parts(d)
        for t in TABLES:
            on_disk = {p.stem for p in (d / t).glob("*.parquet")}
            orphans = sorted(on_disk - set(parts[d]))
            if orphans:
                problems.append(f"{d}/{t}: {len(orphans)} part files without a manifest entry: {orphans[:3]}")
    for t in TABLES:
        try:
            a, b = load(d1, t, parts[d1]), load(d2, t, parts[d2])
        except Exception as e:  # noqa: BLE001
            problems.append(f"{t}: cannot load: {e}")
            continue
        if a.schema == b.schema and a.equals(b):
            summary.append(f"{t}: {a.height} rows equal")
        else:
            problems.extend(diff_summary(t, a, b, str(d1), str(d2)))
            continue
        if t == "runs":
            for d, parts_df in ((d1, a), (d2, b)):
                f = d / "runs.parquet"
                if f.exists():
                    whole = canonical(pl.read_parquet(f), t)
                    if not (whole.schema == parts_df.schema and whole.equals(parts_df)):
                        problems.extend(diff_summary(f"{d}/runs.parquet vs runs/*.parquet", whole,
                                                     parts_df, "runs.parquet", "runs/"))
    for line in summary:
        print(f"compare: {line}")
    if problems:
        print(f"compare: MISMATCH between {d1} and {d2}:")
        for line in problems:
            print(f"  {line}")
        return 1
    print(f"compare: {d1} and {d2} hold the same rows (runs without wall_s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
