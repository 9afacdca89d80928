#!/usr/bin/env bash
# How rsem scales with the number of runs: the paper protocol on grids of 300, 3 000 and
# 30 000 runs (100, 1 000 and 10 000 seeds × β ∈ {−0.01, 0, +0.01}; 30 000 = 100× the paper
# grid), each with `rsem run --threads T` into a fresh dataset. Records per grid: wall time,
# real env-steps/s and lane occupancy (from the run summary), peak RSS (GNU time's maximum
# resident set size, or VmHWM via python's resource module where GNU time is missing), the
# dataset's size on disk; then whether time grows linearly with runs (seconds per run and
# per env-step of each grid against the smallest one).
#
#   benches/scale.sh                 # 300, 3000, 30000 runs on 2 threads
#   SIZES="100 1000" THREADS=1 benches/scale.sh   # seeds per β to run, thread count
#
# Writes results/bench/<date>-scale.md and .jsonl (OUT_DIR overrides the folder), with the
# load average before and after every grid: the machine may be shared. Measures, never judges.
# The 30 000-run grid takes ≈ 6–10 min on 2 unloaded cores.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT_DIR="${OUT_DIR:-results/bench}"
SIZES="${SIZES:-100 1000 10000}"
THREADS="${THREADS:-2}"
log() { echo "[scale] $*" >&2; }
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

# Reuses the dependencies built for the test targets (a lib+bin-only build resolves other
# features and rebuilds arrow/parquet).
cargo test --release --no-run --quiet
bin=target/release/rsem

jsonl="$tmp/scale.jsonl"
: > "$jsonl"
for seeds in $SIZES; do
    runs=$((3 * seeds))
    grid="$tmp/scale-$seeds.yaml"
    cat > "$grid" <<EOF
name: scale-$runs
description: "paper protocol, beta in {-0.01, 0, +0.01} x $seeds seeds"
grid:
  beta: [-0.01, 0.0, 0.01]
  seeds: $seeds
EOF
    load0="$(cut -d' ' -f1-3 /proc/loadavg)"
    log "$runs runs, $THREADS threads (load $load0)"
    out="$tmp/out-$seeds"
    if [[ -x /usr/bin/time ]]; then
        /usr/bin/time -v -o "$tmp/time-$seeds.txt" \
            "$bin" run "$grid" --out "$out" --threads "$THREADS" --force 2> "$tmp/run-$seeds.err"
        rss_kb="$(awk -F: '/Maximum resident set size/ {gsub(/ /, "", $2); print $2}' "$tmp/time-$seeds.txt")"
        rss_src="GNU time"
    else
        rss_kb="$(python3 - "$bin" "$grid" "$out" "$THREADS" 2> "$tmp/run-$seeds.err" <<'PY'
import resource, subprocess, sys
b, g, o, t = sys.argv[1:]
subprocess.run([b, "run", g, "--out", o, "--threads", t, "--force"], check=True)
print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
PY
)"
        rss_src="getrusage"
    fi
    load1="$(cut -d' ' -f1-3 /proc/loadavg)"
    line="$(grep -E 'env-steps in' "$tmp/run-$seeds.err" | tail -1)"
    echo "$line" >&2
    disk_kb="$(du -sk "$out" | cut -f1)"
    python3 - "$line" "$runs" "$THREADS" "$rss_kb" "$rss_src" "$disk_kb" "$load0" "$load1" >> "$jsonl" <<'PY'
import json, re, sys
line, runs, threads, rss, src, disk, l0, l1 = sys.argv[1:]
m = re.search(r"([\d.]+)M env-steps in ([\d.]+)s \(([\d.]+)M/s", line)
occ = re.search(r"lane occupancy ([\d.]+)%", line)
print(json.dumps({"what": "scale", "runs": int(runs), "threads": int(threads),
                  "env_steps": round(float(m.group(1)) * 1e6), "wall_s": float(m.group(2)),
                  "steps_per_s": float(m.group(3)) * 1e6,
                  "lane_occupancy": float(occ.group(1)) / 100 if occ else None,
                  "peak_rss_mib": round(int(rss) / 1024, 1), "rss_source": src,
                  "dataset_mib": round(int(disk) / 1024, 1),
                  "loadavg_before": l0.split(), "loadavg_after": l1.split()}))
PY
    rm -rf "$out"
done

mkdir -p "$OUT_DIR"
python3 - "$jsonl" "$OUT_DIR" <<'PY'
import datetime, json, os, platform, subprocess, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
out_dir = sys.argv[2]
cpu = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")), platform.processor())
rustc = subprocess.run(["rustc", "--version"], capture_output=True, text=True).stdout.strip()
date = datetime.datetime.now().strftime("%Y-%m-%d")
base = rows[0]
md = [f"# rsem scale bench — {date}", "",
      f"- CPU: {cpu} ({os.cpu_count()} cores), {rustc}; `rsem run --threads {base['threads']}`, paper protocol,",
      "  β ∈ {−0.01, 0, +0.01} × seeds; peak RSS of the whole process; the machine may be shared (load averages below).",
      "- Linear means: seconds per run and per million env-steps stay flat as the grid grows (ratios to the smallest grid).",
      "", "| runs | wall | env-steps | M env-steps/s | s per run (× smallest) | s per M env-steps (× smallest) | lane occupancy | peak RSS | dataset | load before → after |",
      "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
for r in rows:
    spr = r["wall_s"] / r["runs"]
    sps = r["wall_s"] / (r["env_steps"] / 1e6)
    spr0 = base["wall_s"] / base["runs"]
    sps0 = base["wall_s"] / (base["env_steps"] / 1e6)
    occ = f"{r['lane_occupancy']:.1%}" if r["lane_occupancy"] is not None else "n/a"
    md.append(f"| {r['runs']:,} | {r['wall_s']:.1f} s | {r['env_steps'] / 1e6:,.0f} M | {r['steps_per_s'] / 1e6:.1f} | "
              f"{spr * 1e3:.2f} ms ({spr / spr0:.2f}×) | {sps * 1e3:.1f} ms ({sps / sps0:.2f}×) | {occ} | "
              f"{r['peak_rss_mib']:.0f} MiB | {r['dataset_mib']:.0f} MiB | {' '.join(r['loadavg_before'])} → {' '.join(r['loadavg_after'])} |")
text = "\n".join(md) + "\n"
print(text)
stem = os.path.join(out_dir, f"{date}-scale")
open(stem + ".md", "w").write(text)
with open(stem + ".jsonl", "w") as f:
    f.write(json.dumps({"meta": {"date": date, "cpu": cpu, "cores": os.cpu_count(), "rustc": rustc}}) + "\n")
    for r in rows:
        f.write(json.dumps(r) + "\n")
print(f"[scale] wrote {stem}.md and {stem}.jsonl", file=sys.stderr)
PY
