#!/usr/bin/env bash
# The writer thread's CPU beside the trainers', per 2-thread paper-grid run, for one or more
# rsem binaries in alternating rounds (so host drift hits each alike):
#
#   bash benches/writer_share.sh ROUNDS BIN [BIN ...]
#
# e.g. a release build of the previous commit against this one. Each line: the binary, the
# `rsem-writer` thread's run time, the `rsem-train-*` threads' summed run time (ms, from
# `perf sched latency`) and writer / trainers. Why it matters: on a machine whose every core
# trains, the writer's CPU is taken from training, while a 1-thread run on 2 cores gets it
# for free, so 2-thread efficiency is at most trainers / (trainers + writer) even on
# hardware that scales perfectly. Needs Linux `perf` with sched tracepoints (root or
# kernel.perf_event_paranoid ≤ 1).
set -euo pipefail
if [ $# -lt 2 ]; then
    echo "usage: $0 ROUNDS BIN [BIN ...]" >&2
    exit 2
fi
rounds=$1
shift
if ! [[ "$rounds" =~ ^[0-9]{1,4}$ ]] || [ "$rounds" -lt 1 ] || [ "$rounds" -gt 1000 ]; then
    echo "$0: ROUNDS=$rounds: expected a whole number of rounds from 1 to 1000" >&2
    exit 2
fi
for b in "$@"; do
    [ -x "$b" ] || { echo "$0: BIN $b: not an executable file" >&2; exit 2; }
done
command -v perf >/dev/null || { echo "$0: needs perf (linux-perf / linux-tools)" >&2; exit 2; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
for r in $(seq "$rounds"); do
    for b in "$@"; do
        rm -rf "$tmp/ds"
        perf sched record -q -o "$tmp/sched.data" -- "$b" run --out "$tmp/ds" --threads 2 --quiet >/dev/null 2>&1
        perf sched latency -i "$tmp/sched.data" 2>/dev/null | awk -v b="$b" -v r="$r" '
            /rsem-writer/ { split($0, a, "|"); w += a[2] + 0 }
            /rsem-train/  { split($0, a, "|"); t += a[2] + 0 }
            END { if (t == 0) { print b ": no rsem-train threads traced" > "/dev/stderr"; exit 1 }
                  printf "round %d %s writer %.1f ms trainers %.1f ms writer/trainers %.2f%%\n", r, b, w, t, 100 * w / t }'
    done
done
