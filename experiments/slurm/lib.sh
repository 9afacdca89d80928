# shellcheck shell=bash
# lib.sh — small bash helpers for end-to-end tests against the cluster that
# experiments/slurm/ci-cluster.sh starts.  Source it:  . experiments/slurm/lib.sh
#
#   slurm_wait_job JOBID [timeout_s]   wait until JOBID (a job, an array job, or one
#                                      element like 12_3) and all its array elements have
#                                      left squeue.  0 = gone, 1 = timeout, 2 = usage.
#   slurm_job_states JOBID             one line per job record, from `scontrol show job`:
#                                        <id> <JobState> <ExitCode>
#                                      e.g.  "12_0 COMPLETED 0:0", "12_[2-3] PENDING 0:0",
#                                      "13 FAILED 1:0".  1 if slurmctld has no record.
#
# Accounting is off on that cluster (no slurmdbd): do not use sacct.  Records of
# finished jobs stay in `scontrol show job` for MinJobAge (600 s) after they end.
# Note: an array element cancelled while still PENDING leaves no record at all
# (slurmctld just clears its bit in the array); a RUNNING one shows CANCELLED.
#
# If SLURM_CONF is unset and /etc/slurm/slurm.conf does not exist, SLURM_CONF is
# pointed at the ci-cluster config (state dir $RSEM_SLURM_DIR, default /tmp/rsem-slurm).

if [[ -z ${SLURM_CONF:-} && ! -e /etc/slurm/slurm.conf && -e ${RSEM_SLURM_DIR:-/tmp/rsem-slurm}/slurm.conf ]]; then
  export SLURM_CONF="${RSEM_SLURM_DIR:-/tmp/rsem-slurm}/slurm.conf"
fi

slurm_wait_job() {
  local job=${1:-} timeout=${2:-300} out err rc start
  if [[ -z $job ]]; then
    echo "usage: slurm_wait_job JOBID [timeout_s]" >&2
    return 2
  fi
  start=$SECONDS
  while :; do
    err=$(mktemp)
    rc=0
    out=$(squeue -h -j "$job" -o '%i %T' 2>"$err") || rc=$?
    if ((rc == 0)) && [[ -z $out ]]; then
      rm -f "$err"; return 0
    fi
    if ((rc != 0)) && grep -qi 'invalid job id' "$err"; then
      # record already purged: gone
      rm -f "$err"; return 0
    fi
    # rc != 0 for another reason (controller busy/unreachable): keep trying until timeout
    if ((rc != 0)); then out="squeue failed: $(<"$err")"; fi
    rm -f "$err"
    if ((SECONDS - start >= timeout)); then
      echo "slurm_wait_job: job $job still present after ${timeout}s:" >&2
      printf '%s\n' "$out" >&2
      return 1
    fi
    sleep 1
  done
}

slurm_job_states() {
  local job=${1:-} out
  if [[ -z $job ]]; then
    echo "usage: slurm_job_states JOBID" >&2
    return 2
  fi
  out=$(scontrol show job -o "$job" 2>/dev/null) || return 1
  [[ -n $out ]] || return 1
  awk '
    {
      id = ""; aj = ""; at = ""; st = ""; ec = "";
      for (i = 1; i <= NF; i++) {
        split($i, kv, "=");
        if (kv[1] == "JobId") id = kv[2];
        else if (kv[1] == "ArrayJobId") aj = kv[2];
        else if (kv[1] == "ArrayTaskId") at = substr($i, length("ArrayTaskId=") + 1);
        else if (kv[1] == "JobState") st = kv[2];
        else if (kv[1] == "ExitCode") ec = kv[2];
      }
      if (aj != "" && at != "") {
        key = at; sub(/[^0-9].*/, "", key);
        if (at ~ /^[0-9]+$/) name = aj "_" at; else name = aj "_[" at "]";
      } else { key = 0; name = id }
      printf "%d\t%s %s %s\n", key, name, st, ec;
    }' <<<"$out" | sort -n -k1,1 | cut -f2-
}
