#!/usr/bin/env bash
# rsem against its peers (PyTorch, numpy, JAX, env-only), side by side in one invocation.
#
#   benches/compare.sh            # full mode: the paper grid for rsem, the full peer protocol
#   QUICK=1 benches/compare.sh    # quick: peers in PEERS_QUICK mode (rsem still runs the grid)
#
# Builds rsem (release); runs `rsem run` on the paper grid (300 agents × (1000 train + 500
# test episodes)) with --threads 1 and 2, alternating, ROUNDS times (default 5: one run is
# ≈ 1 s, so a single pair is noise-dominated), and reads real env-steps/s from each run's
# summary line; the table uses the median of each thread count; per round also two
# 1-thread runs at once and, without Parquet, the fingerprint example alone and two at once
# (the host's own ceilings for 2-thread efficiency, with and without rsem's writers);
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
ISAS=portable
if grep -qw avx2 /proc/cpuinfo 2>/dev/null; then ISAS="portable avx2"; fi
# record_run ERRFILE THREADS T0 T1 ROUND WHAT: one JSON line from a run's summary line.
record_run() {
    local line
    line="$(grep -E 'env-steps in' "$1" | tail -1)"
    echo "$line" >&2
    python3 - "$line" "$2" "$3" "$4" "$5" "$6" >> "$rsem_jsonl" <<'PY'
import json, re, sys
line, threads, t0, t1, rnd, what = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]), int(sys.argv[5]), sys.argv[6]
m = re.search(r"([\d.]+)M env-steps in ([\d.]+)s \(([\d.]+)M/s", line)
occ = re.search(r"lane occupancy ([\d.]+)%", line)
print(json.dumps({"peer": "rsem", "what": what, "threads": threads, "round": rnd, "agents": 300,
                  "env_steps": round(float(m.group(1)) * 1e6), "sweep_s": float(m.group(2)),
                  "steps_per_s": float(m.group(3)) * 1e6, "process_wall_s": round(t1 - t0, 3),
                  "lane_occupancy": float(occ.group(1)) / 100 if occ else None}))
PY
}
# record_fp ERRFILE WHAT: the fingerprint example's JSON line, its compute time (train + test)
# as compute_s, for the current $round.
record_fp() {
    grep '^{' "$1" | python3 -c 'import json,sys; d=json.loads(sys.stdin.read()); d.update(peer="rsem", what=sys.argv[1], round=int(sys.argv[2]), compute_s=d["train_s"] + d["test_s"]); print(json.dumps(d))' "$2" "$round" >> "$rsem_jsonl"
}
# timed_run WHAT THREADS [GRID]: one `rsem run` into a fresh dataset, recorded as WHAT for
# the current $round (an RSEM_ISA given before the call reaches rsem).
timed_run() {
    local what="$1" threads="$2" out="$tmp/run-$1" t0 t1
    shift 2
    rm -rf "$out"
    t0=$(date +%s.%N)
    target/release/rsem run "$@" --out "$out" --threads "$threads" 2> "$out.err"
    t1=$(date +%s.%N)
    record_run "$out.err" "$threads" "$t0" "$t1" "$round" "$what"
}
# Per round: the grid on 1 thread, on 2 threads, and — the machine's own ceiling for
# 2-thread efficiency — two independent 1-thread runs at once (no sharing at all between
# them, so whatever they lose against a lone 1-thread run is the hardware's: shared caches,
# memory, clocks, a hypervisor's placement).
for round in $(seq 1 "$ROUNDS"); do
    for threads in 1 2; do
        log "rsem run (paper grid) --threads $threads, round $round/$ROUNDS"
        timed_run paper_grid "$threads"
    done
    log "two independent rsem runs (paper grid) --threads 1 at once, round $round/$ROUNDS"
    rm -rf "$tmp/pair-a" "$tmp/pair-b"
    t0=$(date +%s.%N)
    target/release/rsem run --out "$tmp/pair-a" --threads 1 2> "$tmp/pair-a.err" &
    pid=$!
    target/release/rsem run --out "$tmp/pair-b" --threads 1 2> "$tmp/pair-b.err"
    wait "$pid"
    t1=$(date +%s.%N)
    record_run "$tmp/pair-a.err" 1 "$t0" "$t1" "$round" pair_1thread
    record_run "$tmp/pair-b.err" 1 "$t0" "$t1" "$round" pair_1thread
    # The same ceiling without rsem's writer threads or any Parquet: the fingerprint example
    # (compute only, 1 thread) alone, then two at once. What this loses is the host's alone.
    log "fingerprint example (compute only, no Parquet) alone, then two at once, round $round/$ROUNDS"
    target/release/examples/fingerprint 96 2> "$tmp/fpl.err" > /dev/null
    record_fp "$tmp/fpl.err" lone_compute
    target/release/examples/fingerprint 96 2> "$tmp/fpa.err" > /dev/null &
    pid=$!
    target/release/examples/fingerprint 96 2> "$tmp/fpb.err" > /dev/null
    wait "$pid"
    record_fp "$tmp/fpa.err" pair_compute
    record_fp "$tmp/fpb.err" pair_compute
    log "rsem run benches/peer-workload.yaml (the JAX peer's 300 agents at beta = 0) --threads 2, round $round/$ROUNDS"
    timed_run peer_workload 2 benches/peer-workload.yaml
    # The instruction-set paths on the paper grid (same bits on each; the default above is
    # the best this CPU has), and baseline: critic against the paper grid's none.
    for isa in $ISAS; do
        log "rsem run (paper grid) --threads 2, RSEM_ISA=$isa, round $round/$ROUNDS"
        RSEM_ISA="$isa" timed_run "isa_$isa" 2
    done
    log "rsem run experiments/paper-critic.yaml --threads 2, round $round/$ROUNDS"
    timed_run paper_critic 2 experiments/paper-critic.yaml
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
# The hardware's ceiling: a lone 1-thread run's throughput against that of each of two
# independent 1-thread runs at the same time (their mean), per round, median.
pairs = [r for r in rsem if r.get("what") == "pair_1thread"]
ceil = [a["steps_per_s"] / (sum(p["steps_per_s"] for p in pairs if p["round"] == a["round"]) / 2)
        for a in grid_runs(1) if any(p["round"] == a["round"] for p in pairs)]
ceiling = 1 / statistics.median(ceil) if ceil else None
# The same without Parquet (fingerprint example): a lone run's compute time / the mean of the
# two at once, per round, median.
lone_c = {r["round"]: r["compute_s"] for r in rsem if r.get("what") == "lone_compute"}
pair_c = [r for r in rsem if r.get("what") == "pair_compute"]
ceil_c = [lone_c[k] / (sum(p["compute_s"] for p in pair_c if p["round"] == k) / 2)
          for k in lone_c if sum(p["round"] == k for p in pair_c) == 2]
ceiling_c = statistics.median(ceil_c) if ceil_c else None
n = len(grid_runs(1))
def med(what, key="sweep_s"):
    v = [r[key] for r in rsem if r.get("what") == what]
    return statistics.median(v) if v else None
s_port, s_avx2 = med("isa_portable"), med("isa_avx2")
# Cost per env-step: sweep time / real env-steps (the critic changes what is learnt, hence
# how many steps the runs take).
critic_ratio = (statistics.median(r["sweep_s"] / r["env_steps"] for r in rsem if r.get("what") == "paper_critic")
                / statistics.median(r["sweep_s"] / r["env_steps"] for r in grid_runs(2))) if med("paper_critic") else None
pw = [r for r in rsem if r.get("what") == "peer_workload"]
rw = statistics.median(r["steps_per_s"] for r in pw)
sw = statistics.median(r["sweep_s"] for r in pw)
spread = f"; per round {per_round[0]:.1%}–{per_round[-1]:.1%}" if n > 1 else ""
occ_note = f"; lane occupancy {min(occ2):.1%}–{max(occ2):.1%}" if occ2 else ""
rows = [(f"rsem, paper grid, 1 thread (train+test, Parquet written; median of {n}: {s1:.2f} s)", r1, "", ""),
        (f"rsem, paper grid, 2 threads (median of {n}: {s2:.2f} s)", r2, "", f"2-thread efficiency {r2 / (2 * r1):.1%}{spread}{occ_note}"),
        (f"rsem, the JAX peer's workload (benches/peer-workload.yaml: 300 agents at β = 0), 2 threads (median of {n}: {sw:.2f} s)", rw, "", ""),
        (f"rsem, paper grid, 2 threads, RSEM_ISA=portable (median of {n}: {s_port:.2f} s)", med("isa_portable", "steps_per_s"), "",
         f"portable / AVX2 time {s_port / s_avx2:.2f}×" if s_avx2 else "no AVX2 on this CPU"),
        *([(f"rsem, paper grid, 2 threads, RSEM_ISA=avx2 (median of {n}: {s_avx2:.2f} s)", med("isa_avx2", "steps_per_s"), "", "")] if s_avx2 else []),
        (f"rsem, experiments/paper-critic.yaml (baseline: critic), 2 threads (median of {n}: {med('paper_critic'):.2f} s)", med("paper_critic", "steps_per_s"), "",
         f"cost per env-step, critic / none (paper grid 2t): {critic_ratio:.2f}×"),
        ("rsem, two independent paper-grid runs on 1 thread each, at once (per run)",
         statistics.median(p["steps_per_s"] for p in pairs) if pairs else float("nan"), "",
         f"hardware ceiling for 2-thread efficiency {ceiling:.1%}; rsem reaches {r2 / (2 * r1) / ceiling:.1%} of it" if ceiling else ""),
        *([("rsem, compute only (fingerprint example, 96 agents, no Parquet), two 1-thread processes at once (per process)",
            statistics.median((p["train_env_steps"] + p["test_env_steps"]) / p["compute_s"] for p in pair_c), "",
            f"compute-only ceiling for 2-thread efficiency {ceiling_c:.1%} (per round {min(ceil_c):.1%}–{max(ceil_c):.1%})")] if ceiling_c else []),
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
        jax_s = p["train_s"] + p["test_s"]
        note += (f"; env-steps/s, rsem grid 2t / peer {r2 / sps:,.1f}×; run time without compile"
                 f" ({jax_s:.1f} s), peer / rsem same workload 2t {jax_s / sw:,.1f}×,"
                 f" peer / rsem paper grid 2t {jax_s / s2:,.1f}×")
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
jax = next((p for p in peers if p["peer"] == "jax_vmap" and "skipped" not in p), None)
goals = ["", "Throughput goals, all from this run:", ""]
if jax:
    jax_s = jax["train_s"] + jax["test_s"]
    jsps = jax.get("real_steps_per_s") or jax.get("steps_per_s")
    goals.append(f"- rsem vs JAX jit+vmap ({jax['agents']} agents; goal ≥ 60×): run time without compile, peer {jax_s:.1f} s"
                 f" / rsem paper grid 2 threads {s2:.2f} s = {jax_s / s2:.1f}×; / rsem on the peer's own workload {sw:.2f} s = {jax_s / sw:.1f}×;"
                 f" real env-steps per second, rsem paper grid 2 threads / peer = {r2 / jsps:.1f}×")
goals.append(f"- training lane occupancy, paper grid 2 threads (goal ≥ 95%): {min(occ2):.1%}–{max(occ2):.1%}" if occ2 else "- lane occupancy: not reported")
if s_avx2:
    goals.append(f"- portable / AVX2 time, paper grid 2 threads (goal ≤ 2.5×): {s_port / s_avx2:.2f}×")
goals.append(f"- 2-thread efficiency, paper grid (goal ≥ 95%): {r2 / (2 * r1):.1%} (median; per round {per_round[0]:.1%}–{per_round[-1]:.1%})"
             + (f"; this machine's ceiling (two independent 1-thread runs at once) {ceiling:.1%}" if ceiling else "")
             + (f"; compute only, without Parquet, {ceiling_c:.1%}" if ceiling_c else ""))
if critic_ratio:
    goals.append(f"- baseline: critic / none, cost per env-step, 2 threads (goal ≤ 1.6×): {critic_ratio:.2f}×")
md += goals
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
