#!/usr/bin/env bash
# rsem against its peers (PyTorch, numpy, JAX, env-only), side by side in one invocation.
#
#   benches/compare.sh            # full mode: the paper grid for rsem, the full peer protocol
#   QUICK=1 benches/compare.sh    # quick: peers in PEERS_QUICK mode (rsem still runs the grid)
#
# Builds rsem (release); runs `rsem run` on the paper grid (300 agents × (1000 train + 500
# test episodes)) with --threads 1 and 2, alternating, ROUNDS times (default 5: one run is
# ≈ 1 s, so a single pair is noise-dominated), and reads real env-steps/s from each run's
# summary line; the table uses the median of each thread count;
# runs examples/fingerprint (48 paper-protocol agents in packs of 16 on one thread) for the
# per-agent train and test times, per-phase throughput, lane occupancy and raw SoA stepping;
# runs benches/peers/run_peers.sh; then prints a table of ratios (rsem / peer, real env-steps
# per second, same workload) and writes results/bench/<date>-<cpu>.md and .jsonl with the
# date, CPU model, core count, rustc and Python package versions.
#
# Knobs: QUICK=1; ROUNDS (default 5); PEERS_VENV, PEERS_NO_INSTALL, PEERS_*_ARGS (passed to
# run_peers.sh; PEERS_JAX_ARGS defaults to --agents 300, the paper grid's agent count, so the
# JAX ratio compares the same 300 agents); OUT_DIR (default results/bench). The machine may be shared: the load average is recorded with the results,
# and every number in one table comes from the same invocation.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT_DIR="${OUT_DIR:-results/bench}"
MODE=full
if [[ -n "${QUICK:-}" && "${QUICK}" != 0 ]]; then MODE=quick; fi
ROUNDS="${ROUNDS:-5}"
if [[ ! "$ROUNDS" =~ ^[1-9][0-9]?$ ]]; then
    echo "[compare] ROUNDS must be an integer 1..99, got '$ROUNDS'" >&2
    exit 2
fi
if [[ "$MODE" == full ]]; then export PEERS_JAX_ARGS="${PEERS_JAX_ARGS:---agents 300}"; fi
log() { echo "[compare] $*" >&2; }
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

log "building rsem (release)"
# Test targets and examples: a lib+bin-only build resolves dependency features differently
# and rebuilds arrow/parquet from scratch (~10 min); this reuses what the tests built.
cargo test --release --no-run --quiet

rsem_jsonl="$tmp/rsem.jsonl"
: > "$rsem_jsonl"
for round in $(seq 1 "$ROUNDS"); do
    for threads in 1 2; do
        log "rsem run (paper grid) --threads $threads, round $round/$ROUNDS"
        rm -rf "$tmp/paper"
        t0=$(date +%s.%N)
        target/release/rsem run --out "$tmp/paper" --threads "$threads" 2> "$tmp/run.err"
        t1=$(date +%s.%N)
        line="$(grep -E 'env-steps in' "$tmp/run.err" | tail -1)"
        echo "$line" >&2
        python3 - "$line" "$threads" "$t0" "$t1" "$round" >> "$rsem_jsonl" <<'PY'
import json, re, sys
line, threads, t0, t1, rnd = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]), int(sys.argv[5])
m = re.search(r"([\d.]+)M env-steps in ([\d.]+)s \(([\d.]+)M/s", line)
occ = re.search(r"lane occupancy ([\d.]+)%", line)
print(json.dumps({"peer": "rsem", "what": "paper_grid", "threads": threads, "round": rnd, "agents": 300,
                  "env_steps": round(float(m.group(1)) * 1e6), "sweep_s": float(m.group(2)),
                  "steps_per_s": float(m.group(3)) * 1e6, "process_wall_s": round(t1 - t0, 3),
                  "lane_occupancy": float(occ.group(1)) / 100 if occ else None}))
PY
    done
done
log "rsem fingerprint example (48 agents, 1 thread: per-agent train/test times)"
target/release/examples/fingerprint 48 2> "$tmp/fp.err" > "$tmp/fp.out"
cat "$tmp/fp.out" >&2
grep '^{' "$tmp/fp.err" | python3 -c 'import json,sys; d=json.loads(sys.stdin.read()); d.update(peer="rsem", what="agents_1thread"); print(json.dumps(d))' >> "$rsem_jsonl"

log "peers ($MODE)"
peers_jsonl="$tmp/peers.jsonl"
if [[ "$MODE" == quick ]]; then export PEERS_QUICK=1; else unset PEERS_QUICK || true; fi
benches/peers/run_peers.sh "$peers_jsonl"

mkdir -p "$OUT_DIR"
python3 - "$rsem_jsonl" "$peers_jsonl" "$OUT_DIR" "$MODE" "${PEERS_VENV:-benches/peers/.venv}" <<'PY'
import datetime, json, os, platform, re, subprocess, sys
rsem_path, peers_path, out_dir, mode, venv = sys.argv[1:]
rsem = [json.loads(l) for l in open(rsem_path) if l.strip()]
peers = [json.loads(l) for l in open(peers_path) if l.strip().startswith("{")]
cpu = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")), platform.processor())
cores = os.cpu_count()
rustc = subprocess.run(["rustc", "--version"], capture_output=True, text=True).stdout.strip()
try:
    load = open("/proc/loadavg").read().split()[:3]
except OSError:
    load = []
versions = {}
for p in peers:
    versions.update(p.get("versions") or {})
date = datetime.datetime.now().strftime("%Y-%m-%d")
meta = {"date": date, "cpu": cpu, "cores": cores, "rustc": rustc, "mode": mode,
        "loadavg": load, "python_versions": versions}
import statistics
def grid_runs(t):
    return [r for r in rsem if r.get("what") == "paper_grid" and r["threads"] == t]
fp = next(r for r in rsem if r.get("what") == "agents_1thread")
r1 = statistics.median(r["steps_per_s"] for r in grid_runs(1))
r2 = statistics.median(r["steps_per_s"] for r in grid_runs(2))
s1 = statistics.median(r["sweep_s"] for r in grid_runs(1))
s2 = statistics.median(r["sweep_s"] for r in grid_runs(2))
# Efficiency per round (a 2-thread run against the 1-thread run just before it) as well as
# of the medians: the spread says how much of the figure is noise.
per_round = sorted(b["steps_per_s"] / (2 * a["steps_per_s"]) for a, b in zip(grid_runs(1), grid_runs(2)))
occ2 = [r["lane_occupancy"] for r in grid_runs(2) if r.get("lane_occupancy") is not None]
n = len(grid_runs(1))
spread = f"; per round {per_round[0]:.1%}–{per_round[-1]:.1%}" if n > 1 else ""
occ_note = f"; lane occupancy {min(occ2):.1%}–{max(occ2):.1%}" if occ2 else ""
rows = [(f"rsem, paper grid, 1 thread (train+test, Parquet written; median of {n}: {s1:.2f} s)", r1, "", ""),
        (f"rsem, paper grid, 2 threads (median of {n}: {s2:.2f} s)", r2, "", f"2-thread efficiency {r2 / (2 * r1):.1%}{spread}{occ_note}"),
        ("rsem, training only, 1 thread, packs of 16", fp["train_steps_per_s"], "", f"lane occupancy {fp['train_lane_occupancy']:.0%}"),
        ("rsem, test runs only, 1 thread", fp["test_steps_per_s"], "", ""),
        ("rsem, raw SoA stepping, 1024 lanes, 1 thread", fp["raw_env_lane_steps_per_s"], "", "lane-steps/s")]
lines = []
for p in peers:
    if "skipped" in p:
        lines.append((p["peer"], None, None, "skipped: " + p["skipped"]))
        continue
    sps = p.get("real_steps_per_s") or p.get("steps_per_s")
    if p["peer"].startswith("env_only"):
        ref, refname = fp["raw_env_lane_steps_per_s"], "raw"
    else:
        ref, refname = r1, "grid 1t"
    if p["peer"].startswith("env_only"):
        note = f"{p.get('envs', '')} envs, random actions"
    else:
        note = f"{p.get('agents', '')} agents, {p.get('train_episodes', '')}+{p.get('test_episodes', '')} episodes"
    if p["peer"] == "jax_vmap" and sps:
        note += f"; rsem grid 2t / peer {r2 / sps:,.1f}×"
    lines.append((p["peer"], sps, ref / sps if sps else None, f"rsem {refname} / peer; {note}"))
md = [f"# rsem vs peers — {date}", "",
      f"- CPU: {cpu} ({cores} cores), {rustc}; mode: {mode}; load average at the end: {' '.join(load)}",
      f"- Python packages: {', '.join(f'{k} {v}' for k, v in sorted(versions.items())) or 'n/a'}",
      "- Units: real (alive) env-steps per second, wall clock, same workload (paper protocol, β = 0 for peers).",
      f"- Per agent (rsem, 1 thread, packs of 16): train {fp['train_s_per_agent'] * 1e3:.2f} ms, test {fp['test_s_per_agent'] * 1e3:.2f} ms.",
      "", "| what | env-steps/s | note |", "| --- | ---: | --- |"]
md += [f"| {a} | {b / 1e6:.2f} M | {d} |" for a, b, _, d in rows]
md += ["", "| peer | peer env-steps/s | rsem / peer | note |", "| --- | ---: | ---: | --- |"]
md += [f"| {a} | {'' if b is None else f'{b / 1e6:.3f} M'} | {'' if c is None else f'{c:,.1f}×'} | {d} |" for a, b, c, d in lines]
text = "\n".join(md) + "\n"
print(text)
stem = os.path.join(out_dir, f"{date}-{re.sub(r'[^A-Za-z0-9]+', '-', cpu).strip('-')}")
open(stem + ".md", "w").write(text)
with open(stem + ".jsonl", "w") as f:
    f.write(json.dumps({"meta": meta}) + "\n")
    for r in rsem + peers:
        f.write(json.dumps(r) + "\n")
print(f"[compare] wrote {stem}.md and {stem}.jsonl", file=sys.stderr)
PY
