#!/usr/bin/env bash
# The instruction-set paths side by side: examples/fingerprint under every ISA this CPU has
# (RSEM_ISA=portable|avx2|avx512), alternated round by round in one invocation, so that a
# shared or throttled machine slows every path alike. Prints, per path, the median over the
# rounds of the training and test-run wall times and of the process CPU time, and their
# ratios to the fastest path. No thresholds: this measures, it does not judge.
#
#   benches/isa.sh [AGENTS] [ROUNDS]       # defaults: 48 agents (the paper protocol), 5 rounds
#
# Every path must print the same fingerprint (the script says so if not). On aarch64 only
# `portable` exists (NEON): the table then has one row.
set -euo pipefail
cd "$(dirname "$0")/.."
AGENTS="${1:-48}"
ROUNDS="${2:-5}"
cargo build --release --quiet --example fingerprint
bin=target/release/examples/fingerprint
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

isas=(portable)
if grep -qw avx2 /proc/cpuinfo 2>/dev/null; then isas+=(avx2); fi
if grep -qw avx512f /proc/cpuinfo 2>/dev/null && grep -qw avx512bw /proc/cpuinfo \
    && grep -qw avx512dq /proc/cpuinfo && grep -qw avx512vl /proc/cpuinfo; then
    isas+=(avx512)
fi

for r in $(seq 1 "$ROUNDS"); do
    for isa in "${isas[@]}"; do
        # TIMEFORMAT gives the process's user+sys CPU seconds (bash's `time`, no GNU time needed).
        { TIMEFORMAT='%U %S'; time RSEM_ISA="$isa" "$bin" "$AGENTS" \
            > "$tmp/$isa.$r.out" 2> "$tmp/$isa.$r.json"; } 2> "$tmp/$isa.$r.cpu"
        echo "[isa] round $r $isa: $(cat "$tmp/$isa.$r.out")" >&2
    done
done

python3 - "$tmp" "$ROUNDS" "${isas[@]}" <<'PY'
import json, statistics as st, sys
tmp, rounds, isas = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
rows, prints = {}, set()
for isa in isas:
    train, test, cpu = [], [], []
    for r in range(1, rounds + 1):
        d = next(json.loads(l) for l in open(f"{tmp}/{isa}.{r}.json") if l.startswith("{"))
        if d["isa"] != isa:
            sys.exit(f"RSEM_ISA={isa} ran as {d['isa']}")
        train.append(d["train_s"]); test.append(d["test_s"])
        u, s = map(float, open(f"{tmp}/{isa}.{r}.cpu").read().split())
        cpu.append(u + s)
        prints.add(open(f"{tmp}/{isa}.{r}.out").read().split("fingerprint")[-1].strip())
    rows[isa] = (st.median(train), st.median(test), st.median(cpu))
load = open("/proc/loadavg").read().split()[:3]
print(f"fingerprint example, {rounds} alternating rounds, medians; load average {' '.join(load)}")
print(f"fingerprints: {', '.join(sorted(prints))}" + ("" if len(prints) == 1 else "  <-- PATHS DIFFER"))
best = [min(v[i] for v in rows.values()) for i in range(3)]
print(f"{'isa':<9} {'train s':>8} {'test s':>8} {'cpu s':>8}   {'train ×':>7} {'test ×':>7} {'cpu ×':>7}")
for isa, v in rows.items():
    print(f"{isa:<9} {v[0]:8.3f} {v[1]:8.3f} {v[2]:8.3f}   "
          + " ".join(f"{v[i] / best[i]:7.2f}" for i in range(3)))
if "avx2" in rows:
    p, a = rows["portable"], rows["avx2"]
    print("portable / avx2: train {:.2f}×, test {:.2f}×, cpu {:.2f}×".format(
        p[0] / a[0], p[1] / a[1], p[2] / a[2]))
PY
