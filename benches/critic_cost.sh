#!/usr/bin/env bash
# Cost per env-step of `baseline: critic` against `baseline: none`, side by side: a 48-run
# grid (16 seeds × β ∈ {−0.01, 0, +0.01}, paper protocol otherwise) run with each baseline
# in alternation (none, critic, none, critic, …) with `rsem run --threads 1`, so that a
# shared machine slows both alike. Cost per env-step = the sweep's wall time / its real
# env-steps (train + test, from the run summary): the critic also changes what is learnt,
# hence how many steps the runs take, so per step is the fair unit. Prints the medians and
# their ratio, with the load average. Measures, never judges.
#
#   benches/critic_cost.sh [ROUNDS]     # default 3 rounds
set -euo pipefail
cd "$(dirname "$0")/.."
ROUNDS="${1:-3}"
cargo test --release --no-run --quiet
bin=target/release/rsem
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
for b in none critic; do
    cat > "$tmp/$b.yaml" <<EOF
name: critic-cost-$b
config:
  baseline: $b
grid:
  beta: [-0.01, 0.0, 0.01]
  seeds: 16
EOF
done
load0="$(cut -d' ' -f1-3 /proc/loadavg)"
for r in $(seq 1 "$ROUNDS"); do
    for b in none critic; do
        "$bin" run "$tmp/$b.yaml" --out "$tmp/out-$b" --threads 1 --force 2> "$tmp/$b.$r.err"
        line="$(grep -E 'env-steps in' "$tmp/$b.$r.err" | tail -1)"
        echo "[critic_cost] round $r $b: $line" >&2
        echo "$b $line" >> "$tmp/lines"
    done
done
python3 - "$tmp/lines" "$load0" <<'PY'
import re, statistics as st, sys
per = {"none": [], "critic": []}
for l in open(sys.argv[1]):
    b, rest = l.split(" ", 1)
    m = re.search(r"([\d.]+)M env-steps in ([\d.]+)s", rest)
    per[b].append(float(m.group(2)) / float(m.group(1)))  # s per M env-steps
load = open("/proc/loadavg").read().split()[:3]
n, c = st.median(per["none"]), st.median(per["critic"])
print(f"48-run grid, --threads 1, {len(per['none'])} alternating rounds, medians; load average {sys.argv[2]} -> {' '.join(load)}")
print(f"none:   {n * 1e3:.1f} ms per M env-steps  (rounds: {', '.join(f'{v * 1e3:.1f}' for v in per['none'])})")
print(f"critic: {c * 1e3:.1f} ms per M env-steps  (rounds: {', '.join(f'{v * 1e3:.1f}' for v in per['critic'])})")
print(f"critic / none per env-step: {c / n:.2f}x")
PY
