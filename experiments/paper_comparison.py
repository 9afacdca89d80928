#!/usr/bin/env python3
"""The paper's single-seed numbers beside ours across 100 seeds, point by point.

    python experiments/paper_comparison.py results/paper-baselines > results/paper/comparison.md

Reads the paper-baselines dataset (the paper grid x baseline in {none, batch_mean,
standardize}; `baseline: none` is the paper grid itself, same seeds) with polars and writes a
markdown section that `rsem report results/paper` embeds into report.md (it includes
DIR/comparison.md when present). Every number is computed here from the Parquet files;
95% CIs are percentile bootstraps over seeds (10 000 resamples, numpy seed 0).
"""
import sys

import numpy as np
import polars as pl

PAPER = {  # Sec. VI: out of 500 test runs, how many fell below 150 steps (one seed each)
    -0.01: 1,
    0.0: 10,
    0.01: 2,
}
RNG = np.random.default_rng(0)


def ci(x, stat=np.mean, reps=10_000):
    x = np.asarray(x, dtype=float)
    idx = RNG.integers(0, len(x), size=(reps, len(x)))
    b = stat(x[idx], axis=1)
    return stat(x), np.percentile(b, 2.5), np.percentile(b, 97.5)


def fmt(t, nd=1):
    return f"{t[0]:.{nd}f} [{t[1]:.{nd}f}, {t[2]:.{nd}f}]"


def main(d):
    tr = pl.read_parquet(f"{d}/train_curves/*.parquet")
    te = pl.read_parquet(f"{d}/test_returns/*.parquet")
    last = (tr.filter(pl.col("episode") >= 900)
              .group_by("baseline", "beta", "seed").agg(pl.col("return").mean().alias("last100")))
    test = (te.group_by("baseline", "beta", "seed")
              .agg((pl.col("return") < 150).sum().alias("below"),
                   pl.col("return").sort().get(25).alias("q05")))
    per = last.join(test, on=["baseline", "beta", "seed"]).sort("baseline", "beta", "seed")
    out = []
    out.append("## The paper's numbers beside ours\n")
    out.append("The paper (Sec. VI) trains one agent per β and reports: both risk-neutral and "
               "risk-sensitive agents reach \"an average training reward near 200\"; of 500 test "
               "runs, 10 (β = 0), 1 (β = −0.01) and 2 (β = +0.01) fell below 150 steps; and Fig. 2 "
               "shows a higher moving-window 0.05-quantile for β = ±0.01 than for β = 0. Below, "
               "the same protocol with 100 seeds per β. Means over seeds with 95% bootstrap CIs; "
               "\"learned\" = mean training return of the last 100 episodes ≥ 195; P(fewer) = "
               "fraction of seeds where the β agent has fewer test runs below 150 than the β = 0 "
               "agent of the same seed (ties ½). Computed by `experiments/paper_comparison.py` "
               f"from `{d}`.\n")
    out.append("| baseline | β | paper: runs < 150 | ours: runs < 150, mean [CI] | median | seeds with ≤ paper's count | last-100 train return | learned | P(fewer than β = 0) |")
    out.append("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for b in ["none", "batch_mean", "standardize"]:
        ref = per.filter((pl.col("baseline") == b) & (pl.col("beta") == 0.0)).sort("seed")
        for beta in [-0.01, 0.0, 0.01]:
            g = per.filter((pl.col("baseline") == b) & (pl.col("beta") == beta)).sort("seed")
            below = g["below"].to_numpy()
            le_paper = float(np.mean(below <= PAPER[beta]))
            learned = float(np.mean(g["last100"].to_numpy() >= 195))
            if beta == 0.0:
                pf = "ref"
            else:
                # Pair by seed explicitly: join on seed, never by row position.
                seeds, ref_seeds = set(g["seed"].to_list()), set(ref["seed"].to_list())
                assert seeds == ref_seeds, (
                    f"baseline {b}, beta {beta}: seed sets differ from beta = 0 "
                    f"(only here: {sorted(seeds - ref_seeds)[:5]}, "
                    f"only at beta = 0: {sorted(ref_seeds - seeds)[:5]})")
                pairs = g.select("seed", "below").join(
                    ref.select("seed", pl.col("below").alias("below_ref")), on="seed",
                    how="inner").sort("seed")
                assert pairs.height == len(seeds)
                a, r = pairs["below"].to_numpy(), pairs["below_ref"].to_numpy()
                score = (a < r) + 0.5 * (a == r)
                pf = fmt(ci(score), 2)
            out.append(f"| {b} | {(f'{beta:+g}' if beta else '0')} | {PAPER[beta]} | {fmt(ci(below))} | {np.median(below):.0f} | "
                       f"{le_paper:.2f} | {fmt(ci(g['last100'].to_numpy()))} | {learned:.2f} | {pf} |")
    out.append("")
    print("\n".join(out))


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "results/paper-baselines")
