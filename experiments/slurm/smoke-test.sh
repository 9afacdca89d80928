#!/usr/bin/env bash
# smoke-test.sh — end-to-end check of the cluster from ci-cluster.sh: a 4-task array,
# scancel of one element, resubmission of that element alone.  Expects the cluster to be up
# (bash experiments/slurm/ci-cluster.sh up).  Exit 0 = all checks passed.
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
# shellcheck source=lib.sh
. "$here/lib.sh"

work=$(mktemp -d /tmp/rsem-slurm-smoke.XXXXXX)
cd "$work"
pass=0 fail=0
check() { # check DESCRIPTION CONDITION...
  local what=$1; shift
  if "$@"; then pass=$((pass + 1)); echo "ok: $what"; else fail=$((fail + 1)); echo "FAIL: $what"; fi
}

# 1. a 4-element array; each task writes ID/COUNT, user and cwd
t0=$SECONDS
j=$(sbatch --parsable --array=0-3 --cpus-per-task=1 -o "$work/a-%A_%a.out" \
      --wrap 'echo $SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT $(id -un) $(pwd); sleep 2')
slurm_wait_job "$j" 120
echo "array $j of 4 x 2 s tasks done in $((SECONDS - t0)) s"
for i in 0 1 2 3; do
  check "task $i output" [ "$(cat "$work/a-${j}_$i.out")" = "$i/4 root $work" ]
done
check "all 4 COMPLETED" [ "$(slurm_job_states "$j" | awk '$2 == "COMPLETED"' | wc -l)" -eq 4 ]

# 2. scancel one element of a running array, then resubmit it alone
j=$(sbatch --parsable --array=0-3 --cpus-per-task=1 -o "$work/b-%A_%a.out" \
      --wrap 'echo $SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT; sleep 3')
scancel "${j}_2"
slurm_wait_job "$j" 120
check "cancelled element 2 left no output" [ ! -e "$work/b-${j}_2.out" ]
for i in 0 1 3; do
  check "task $i output" [ "$(cat "$work/b-${j}_$i.out")" = "$i/4" ]
done
j2=$(sbatch --parsable --array=2 --cpus-per-task=1 -o "$work/b-%A_%a.out" \
       --wrap 'echo $SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT')
slurm_wait_job "$j2" 60
# note: SLURM_ARRAY_TASK_COUNT is 1 in the resubmitted array, not 4
check "resubmitted element 2 output" [ "$(cat "$work/b-${j2}_2.out")" = "2/1" ]
check "resubmitted element COMPLETED" [ "$(slurm_job_states "$j2")" = "${j2}_2 COMPLETED 0:0" ]

# 3. a failing task is visible through scontrol (no accounting/sacct)
j=$(sbatch --parsable --array=0-1 -o /dev/null --wrap '[ $SLURM_ARRAY_TASK_ID = 0 ]')
slurm_wait_job "$j" 60
check "task 1 FAILED with exit 1" [ "$(slurm_job_states "$j" | sed -n 2p)" = "${j}_1 FAILED 1:0" ]

rm -rf "$work"
echo "$pass passed, $fail failed"
[ "$fail" -eq 0 ]
