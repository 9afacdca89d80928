#!/usr/bin/env bash
# e2e.sh RSEM_BIN — end-to-end test of experiments/slurm/sweep.sbatch on a live single-node
# SLURM cluster (experiments/slurm/ci-cluster.sh). CI runs, from the repo root:
#   bash experiments/slurm/e2e.sh target/release/rsem
#
#   Case A  experiments/smoke.yaml as a 4-task array into one DIR: every task COMPLETED,
#           `rsem status` complete, dataset == a local single-process run, row for row.
#   Case B  a slower grid (smoke.yaml with more training and seeds, written to the work dir)
#           as a 4-task array (no SHARDS argument: N inferred from --array=0-3); task 2 is
#           scancel'ed while RUNNING, after its first commit (RSEM_COMMIT_RUNS=1 makes every
#           finished run a commit). Then `rsem status` must exit 3 and list only shard 2/4
#           as missing; a resubmission without SHARDS must be refused by sweep.sbatch;
#           `sbatch --array=2 ... 4` completes the dataset, skipping what task 2 had
#           committed; status complete, no duplicates, == a local run.
#
# Needs root (the cluster runs its daemons as root). Datasets are compared with `rsem diff`
# (all three tables, value for value). The cluster is always stopped on exit.
# Exit status: 0 all checks passed; 1 a check or the set-up failed; 2 usage;
# 3 skipped: SLURM packages unavailable on this machine.
# The work dir (/tmp/rsem-e2e.*) is removed when everything passed, kept otherwise.
set -uo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo=$(cd "$here/../.." && pwd)
cluster="$here/ci-cluster.sh"
sbatch_script="$here/sweep.sbatch"
WAIT_S=${RSEM_E2E_WAIT:-300}

if (($# != 1)); then
  echo "usage: $0 RSEM_BIN" >&2
  exit 2
fi
if [[ ! -x $1 || -d $1 ]]; then
  echo "e2e: $1 is not an executable file (build it first: cargo build --release)" >&2
  exit 1
fi
rsem=$(realpath "$1")

now() { date +%s.%N; }
secs() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.1f", b - a }'; }
log() { printf '[e2e %s] %s\n' "$(date +%T)" "$*"; }

pass=0 fail=0
check() { # check DESCRIPTION COMMAND...
  local what=$1; shift
  if "$@"; then
    pass=$((pass + 1)); echo "ok: $what"
  else
    fail=$((fail + 1)); echo "FAIL: $what"
  fi
}
is() { [[ $1 == "$2" ]]; }

t_stage=$(now)
work=$(mktemp -d /tmp/rsem-e2e.XXXXXX)
cluster_started=0

cleanup() {
  local rc=$?
  trap - EXIT INT TERM
  if ((cluster_started)); then
    log "stopping the cluster"
    bash "$cluster" down || { echo "e2e: ci-cluster.sh down failed" >&2; ((rc == 0)) && rc=1; }
  fi
  if ((rc == 0)); then
    rm -rf "$work"
  else
    echo "e2e: work dir kept for inspection: $work (cluster logs: ${RSEM_SLURM_DIR:-/tmp/rsem-slurm})" >&2
  fi
  exit "$rc"
}
trap cleanup EXIT
trap 'echo "e2e: interrupted" >&2; exit 130' INT TERM

# --- cluster -----------------------------------------------------------------
log "starting the cluster (ci-cluster.sh up)"
t0=$(now)
cluster_started=1
bash "$cluster" up
rc=$?
t_up=$(secs "$t0" "$(now)")
if ((rc == 3)); then
  cluster_started=0
  echo "SKIPPED: SLURM packages unavailable"
  exit 3
elif ((rc != 0)); then
  echo "e2e: ci-cluster.sh up failed (exit $rc)" >&2
  exit 1
fi
eval "$(bash "$cluster" env)"
# shellcheck source=lib.sh source-path=SCRIPTDIR
. "$here/lib.sh"
log "cluster up in $t_up s; work dir $work"
cd "$work" || exit 1

# submit SBATCH_ARGS... : sbatch --parsable, job id on stdout ('' on failure)
submit() {
  local out
  if ! out=$(sbatch --parsable "$@"); then
    echo "e2e: sbatch $* failed" >&2
    return 1
  fi
  echo "${out%%;*}"
}

# states JOB: "task state exitcode" lines, e.g. "0 COMPLETED 0:0"
states() { slurm_job_states "$1" | sed -E "s/^$1_([0-9]+) /\1 /"; }

# show_job JOB: states and the tails of its output files (for failures)
show_job() {
  local f
  echo "--- job $1 states:"; slurm_job_states "$1" || echo "(no record)"
  for f in "$work"/rsem-"$1"_*.out; do
    [[ -e $f ]] || continue
    echo "--- $f (last 15 lines):"; tail -n 15 "$f"
  done
}

wait_job() { # wait_job JOB WHAT
  if ! slurm_wait_job "$1" "$WAIT_S"; then
    echo "e2e: $2 (job $1) did not finish within $WAIT_S s" >&2
    scancel "$1" 2>/dev/null
    return 1
  fi
}

# status_of DIR: run `rsem status DIR`, output in $status_out, exit code in $status_rc
status_of() {
  status_rc=0
  status_out=$("$rsem" status "$1" 2>&1) || status_rc=$?
  printf '%s\n' "$status_out" | sed 's/^/  status| /'
}
no_dups() { ! grep -q -e DUPLICATED -e INCONSISTENT <<<"$status_out"; }
same_data() { "$rsem" diff "$1" "$2"; }
all_completed() { # all_completed JOB TASKS...
  local j=$1 got want; shift
  got=$(states "$j" | awk '{ print $1, $2, $3 }')
  want=$(for i in "$@"; do echo "$i COMPLETED 0:0"; done)
  [[ $got == "$want" ]] || { echo "  expected: $(tr '\n' ';' <<<"$want")  got: $(tr '\n' ';' <<<"$got")"; show_job "$j"; return 1; }
}
out_has() { # out_has FILE PATTERN  (fixed string)
  if [[ -e $1 ]] && grep -qF -- "$2" "$1"; then return 0; fi
  echo "  ${1##*/} lacks '$2'"
  if [[ -e $1 ]]; then tail -n 8 "$1"; else echo "  (no such file)"; fi
  return 1
}
task_ran() { # task_ran JOB TASK SHARDS: its output names the shard, and rsem exited 0
  out_has "$work/rsem-$1_$2.out" "shard $2/$3 of" && out_has "$work/rsem-$1_$2.out" "rsem exit 0"
}

# ============================================================================
# Case A: the smoke grid, 4 tasks, vs one local process
# ============================================================================
echo; log "Case A: experiments/smoke.yaml as a 4-task array vs one local process"
grid_a="$repo/experiments/smoke.yaml"
t0=$(now)
"$rsem" run "$grid_a" --out "$work/local-a" --threads 2 --quiet
rc=$?
t_local_a=$(secs "$t0" "$(now)")
check "A: local run (2 threads) exits 0" is "$rc" 0

t0=$(now)
ja=$(submit --array=0-3 --cpus-per-task=1 --export="ALL,RSEM=$rsem" "$sbatch_script" "$grid_a" "$work/a" 4)
if [[ -n $ja ]]; then
  wait_job "$ja" "Case A array"
  t_array_a=$(secs "$t0" "$(now)")
  log "array $ja done in $t_array_a s (local single process: $t_local_a s)"
  check "A: all 4 tasks COMPLETED 0:0" all_completed "$ja" 0 1 2 3
  for i in 0 1 2 3; do
    check "A: task $i ran shard $i/4 and rsem exited 0" task_ran "$ja" "$i" 4
  done
  status_of "$work/a"
  check "A: rsem status exits 0 (complete)" is "$status_rc" 0
  check "A: no duplicated runs" no_dups
  check "A: array dataset == local dataset, row for row" same_data "$work/local-a" "$work/a"
else
  t_array_a=n/a
  check "A: sbatch of the array" false
fi

# ============================================================================
# Case B: cancel task 2 midway, resubmit it alone
# ============================================================================
echo; log "Case B: 4-task array of a slower grid, scancel task 2 while RUNNING, resubmit it"
grid_b="$work/smoke-slow.yaml"
sed -e 's/^name: smoke$/name: smoke-slow/' \
    -e 's/^\(  train_episodes:\) 60$/\1 3000/' \
    -e 's/^\(  seeds:\) 4$/\1 132/' "$grid_a" >"$grid_b"
slow_grid_ok() {
  grep -qx "  train_episodes: 3000" "$grid_b" && grep -qx "  seeds: 132" "$grid_b" && grep -qx "name: smoke-slow" "$grid_b"
}
# 132 seeds: 99 runs per shard, many 16-lane queue chunks. A task commits each chunk of 16
# agents as it finishes testing, and on SIGTERM finishes the (≤ 16) agents in flight, so it
# must hold far more runs than one chunk to be cancelled midway.
check "B: slower grid written (train_episodes 3000, seeds 132)" slow_grid_ok
n_runs=$("$rsem" grid "$grid_b" | sed -nE 's/^grid .*: ([0-9]+) runs$/\1/p')
per_shard=$(( n_runs > 2 ? (n_runs - 3) / 4 + 1 : 0 ))   # shard 2/4 = run ids 2, 6, 10, ... < n_runs
log "slower grid: $n_runs runs, $per_shard in shard 2/4"

t0=$(now)
"$rsem" run "$grid_b" --out "$work/local-b" --threads 2 --quiet
rc=$?
t_local_b=$(secs "$t0" "$(now)")
check "B: local run (2 threads) exits 0" is "$rc" 0
log "local run of the slower grid: $t_local_b s"

t0=$(now)
# no SHARDS argument here: sweep.sbatch infers N = SLURM_ARRAY_TASK_MAX + 1 = 4
jb=$(submit --array=0-3 --cpus-per-task=1 --export="ALL,RSEM=$rsem,RSEM_COMMIT_RUNS=1" \
       "$sbatch_script" "$grid_b" "$work/b")
cancelled=0 cancel_note="task 2 never seen RUNNING with a commit"
if [[ -n $jb ]]; then
  deadline=$((SECONDS + WAIT_S))
  while ((SECONDS < deadline)); do
    st=$(squeue -h -j "${jb}_2" -o '%T' 2>/dev/null)
    if [[ $st == RUNNING ]] && grep -qsE '"shard": *"2/4"' "$work"/b/manifest/*.json; then
      scancel "${jb}_2" && cancelled=1
      cancel_note="scancel ${jb}_2 at $(secs "$t0" "$(now)") s after submission"
      break
    fi
    if [[ -z $st ]] && ! squeue -h -j "$jb" -o '%i' 2>/dev/null | grep -q .; then
      cancel_note="array finished before task 2 could be cancelled (grid too fast?)"
      break
    fi
    if [[ -z $st ]] && [[ -e $work/rsem-${jb}_2.out ]] && grep -q "rsem exit" "$work/rsem-${jb}_2.out"; then
      cancel_note="task 2 finished before it could be cancelled (grid too fast?)"
      break
    fi
    sleep 0.1
  done
  log "$cancel_note"
  wait_job "$jb" "Case B array"
  t_array_b=$(secs "$t0" "$(now)")
  check "B: task 2 cancelled while RUNNING, after its first commit" is "$cancelled" 1
  for i in 0 1 3; do
    check "B: task $i ran shard $i/4 (N inferred from the array) and rsem exited 0" task_ran "$jb" "$i" 4
  done
  b_states_ok() {
    local got
    got=$(states "$jb" | awk '{ print $1, $2, $3 }' | tr '\n' ';')
    [[ $got == "0 COMPLETED 0:0;1 COMPLETED 0:0;2 CANCELLED "*";3 COMPLETED 0:0;" ]] && return 0
    echo "  got: $got"; show_job "$jb"; return 1
  }
  check "B: tasks 0, 1, 3 COMPLETED 0:0 and task 2 CANCELLED" b_states_ok
  status_of "$work/b"
  check "B: rsem status exits 3 (incomplete) after the cancel" is "$status_rc" 3
  missing_line=$(grep -E '^missing by shard \(of 4\):' <<<"$status_out")
  k=$(sed -nE 's/^missing by shard \(of 4\): 2\/4: ([0-9]+)$/\1/p' <<<"$missing_line")
  midway() {
    if [[ -n $k ]] && ((k > 0 && k < per_shard)); then return 0; fi
    echo "  missing line: '$missing_line'"; return 1
  }
  check "B: status lists only shard 2/4 as missing, midway (0 < missing < $per_shard)" midway
  check "B: status suggests the command for shard 2/4" \
    grep -qE -- "^  rsem run .* --out $work/b --shard 2/4$" <<<"$status_out"
  check "B: no duplicated runs after the cancel" no_dups

  # resubmitting one task without SHARDS must be refused (it would mean shard 2/3)
  jg=$(submit --array=2 --cpus-per-task=1 --export="ALL,RSEM=$rsem" "$sbatch_script" "$grid_b" "$work/b")
  if [[ -n $jg ]]; then
    wait_job "$jg" "resubmission without SHARDS"
    refused() { [[ $(states "$jg") == "2 FAILED 2:0" ]] && out_has "$work/rsem-${jg}_2.out" "pass SHARDS"; }
    check "B: sweep.sbatch refuses --array=2 without SHARDS (FAILED 2:0)" refused
    status_of "$work/b" >/dev/null
    unchanged() { ((status_rc == 3)) && grep -qxF "$missing_line" <<<"$status_out"; }
    check "B: the refused task changed nothing" unchanged
  fi

  t1=$(now)
  jr=$(submit --array=2 --cpus-per-task=1 --export="ALL,RSEM=$rsem" "$sbatch_script" "$grid_b" "$work/b" 4)
  if [[ -n $jr ]]; then
    wait_job "$jr" "resubmitted task 2"
    t_resub=$(secs "$t1" "$(now)")
    check "B: resubmitted task 2 COMPLETED 0:0" all_completed "$jr" 2
    f="$work/rsem-${jr}_2.out"
    check "B: resubmitted task ran shard 2/4, skipping the $((per_shard - ${k:-0})) runs committed before the cancel" \
      out_has "$f" "$per_shard runs in this shard, $((per_shard - ${k:-0})) already committed, ${k:-?} committed now"
    status_of "$work/b"
    check "B: rsem status exits 0 (complete) after the resubmission" is "$status_rc" 0
    check "B: no duplicated runs after the resubmission" no_dups
    check "B: dataset == local dataset, row for row" same_data "$work/local-b" "$work/b"
  else
    t_resub=n/a
    check "B: sbatch of the resubmission" false
  fi
else
  t_array_b=n/a t_resub=n/a
  check "B: sbatch of the array" false
fi

# ============================================================================
echo
log "timings (s): cluster start-up $t_up"
log "  Case A smoke grid: 4-task array (1 CPU each, submit -> all done) $t_array_a vs one local process (2 threads) $t_local_a"
log "  Case B slower grid: local (2 threads) $t_local_b, array with cancel ${t_array_b:-n/a}, resubmitted task ${t_resub:-n/a}"
log "  whole e2e stage (excluding cluster shut-down) $(secs "$t_stage" "$(now)")"
echo "$pass passed, $fail failed"
((fail == 0))
