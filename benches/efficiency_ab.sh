#!/usr/bin/env bash
# 2-thread efficiency of one or more rsem binaries side by side: per round, for each binary
# in turn, a 1-thread and a 2-thread run of the paper grid into fresh datasets; then per
# binary the median times, the efficiency of the medians (t1 / (2·t2)) and of every round.
# Alternating binaries within each round puts them in the same host conditions; on a noisy
# shared host use many rounds (compare.sh's 5 cannot resolve a few points).
#
#   benches/efficiency_ab.sh ROUNDS BIN [BIN...]
#   e.g. benches/efficiency_ab.sh 15 /tmp/rsem-old target/release/rsem
#
# Prints one line per round and binary (binary, 1-thread s, 2-thread s), then the summary,
# all on stdout. Measures, never judges.
set -euo pipefail
if [[ $# -lt 2 || ! "$1" =~ ^[1-9][0-9]{0,2}$ ]]; then
    echo "usage: $0 ROUNDS BIN [BIN...]  (ROUNDS a whole number 1..999)" >&2
    exit 2
fi
rounds="$1"
shift
for b in "$@"; do
    [[ -x "$b" ]] || { echo "[efficiency_ab] not an executable: $b" >&2; exit 2; }
done
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
sweep_s() { grep -oE 'env-steps in [0-9.]+s' "$1" | grep -oE '[0-9.]+'; }
for r in $(seq 1 "$rounds"); do
    for b in "$@"; do
        rm -rf "$tmp/d1" "$tmp/d2"
        "$b" run --out "$tmp/d1" --threads 1 2> "$tmp/e1"
        "$b" run --out "$tmp/d2" --threads 2 2> "$tmp/e2"
        t1="$(sweep_s "$tmp/e1" || true)" t2="$(sweep_s "$tmp/e2" || true)"
        if [[ -z "$t1" || -z "$t2" ]]; then
            echo "[efficiency_ab] $b printed no rsem run summary; its stderr:" >&2
            cat "$tmp/e1" "$tmp/e2" >&2
            exit 1
        fi
        echo "$b $t1 $t2" | tee -a "$tmp/runs"
    done
done
python3 -c '
import collections, statistics, sys
d = collections.defaultdict(list)
for line in sys.stdin:
    b, t1, t2 = line.split()
    d[b].append((float(t1), float(t2)))
for b, v in d.items():
    t1 = statistics.median(x[0] for x in v)
    t2 = statistics.median(x[1] for x in v)
    per = sorted(x[0] / (2 * x[1]) for x in v)
    print(f"{b}: {len(v)} rounds, 1 thread median {t1:.3f} s, 2 threads median {t2:.3f} s, "
          f"efficiency of the medians {t1 / (2 * t2):.1%}, median round {statistics.median(per):.1%}, "
          f"rounds {per[0]:.0%}–{per[-1]:.0%}")
' < "$tmp/runs"
