#!/usr/bin/env python3
"""The headline table of a beta study from its committed report (stdlib only):

    python3 experiments/headline.py results/beta-sweep [--lengths 0.5 0.3 0.7] [--by baseline]

For every beta (rows; beta = 0 shows its own 0.05-quantile as the reference) and value of
the --by axes, per test length: the paired
difference of the 0.05-quantile vs the same seeds' beta = 0 agents, mean over seeds with its
95% bootstrap CI, and P(improvement) = fraction of seed pairs where the beta != 0 agent has
the higher 0.05-quantile (ties 1/2) with its CI; `*` marks a CI that excludes 0 (for
P(improvement): excludes 1/2). Every number is read from DIR/report/summary.csv
(`rsem report`), nothing is recomputed. Prints Markdown.
"""
import argparse
import csv
import os


def f(x):
    return float(x) if x not in ("", "NA") else float("nan")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dir")
    ap.add_argument("--lengths", type=float, nargs="+", default=[0.5, 0.3, 0.7])
    ap.add_argument("--by", nargs="*", default=["baseline"])
    ap.add_argument("--models", type=int, nargs="+", default=None,
                    help="test model indices instead of --lengths (e.g. when two models share a "
                         "length under different conventions)")
    ap.add_argument("--names", nargs="+", default=None,
                    help="column labels of --models (default: model index and length)")
    a = ap.parse_args()
    rows = list(csv.DictReader(open(os.path.join(a.dir, "report", "summary.csv"))))
    cell = {}
    order = []
    for r in rows:
        key = tuple(r[k] for k in a.by) + (f(r["beta"]),)
        if key not in order:
            order.append(key)
        cell[key + ((int(r["model"]),) if a.models else (f(r["model_length"]),))] = r
    order.sort()
    cols = a.models if a.models else a.lengths
    if a.models:
        length = {int(r["model"]): f(r["model_length"]) for r in rows}
        names = a.names or [f"model {m} (L={length[m]:g})" for m in a.models]
    else:
        names = [f"L={L:g}" for L in a.lengths]
    head = list(a.by) + ["beta"]
    for n in names:
        head += [f"Δq05 {n} [95% CI]", f"P(impr.) {n} [95% CI]"]
    print("| " + " | ".join(head) + " |")
    print("|" + "|".join([":---"] * (len(a.by) + 1) + ["---:"] * (2 * len(cols))) + "|")
    for key in order:
        c = list(key[:-1]) + [f"{key[-1]:g}"]
        for L in cols:
            r = cell.get(key + (L,))
            if r is None:
                c += ["NA", "NA"]
                continue
            if key[-1] == 0.0:
                # The reference: its own 0.05-quantile, mean over seeds [CI].
                q, lo, hi = f(r["quantile_mean"]), f(r["quantile_lo"]), f(r["quantile_hi"])
                c += [f"ref: q05 = {q:.1f} [{lo:.1f}, {hi:.1f}]", ""]
                continue
            d, lo, hi = f(r["quantile_diff_mean"]), f(r["quantile_diff_lo"]), f(r["quantile_diff_hi"])
            p, plo, phi = f(r["p_improve"]), f(r["p_improve_lo"]), f(r["p_improve_hi"])
            star = "*" if lo > 0 or hi < 0 else ""
            pstar = "*" if plo > 0.5 or phi < 0.5 else ""
            c.append(f"{d:+.1f} [{lo:+.1f}, {hi:+.1f}]{star}")
            c.append(f"{p:.2f} [{plo:.2f}, {phi:.2f}]{pstar}")
        print("| " + " | ".join(c) + " |")


if __name__ == "__main__":
    main()
