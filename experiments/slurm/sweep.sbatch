#!/usr/bin/env bash
#SBATCH --job-name=rsem
#SBATCH --array=0-3%4
#SBATCH --cpus-per-task=1
#SBATCH --output=rsem-%A_%a.out
#SBATCH --open-mode=append
#SBATCH --requeue
#
# sweep.sbatch — run an rsem grid as a SLURM job array: task I of N runs shard I/N
# (the runs with run_id % N == I) into one shared dataset DIR.
#
# Usage:
#   sbatch [--array=0-N%K] [--cpus-per-task=C] experiments/slurm/sweep.sbatch GRID DIR [SHARDS]
#
#   GRID    grid YAML (relative paths are relative to the submission directory)
#   DIR     dataset directory, shared by all tasks
#   SHARDS  number of shards N. Default: SLURM_ARRAY_TASK_MAX + 1, i.e. --array=0-15 -> 16.
#           Pass it explicitly whenever the array does not start at 0 or does not list every
#           task, above all when RESUBMITTING some tasks: `--array=2` alone has
#           TASK_MAX 2 (and TASK_COUNT 1), so without SHARDS it would not mean shard 2 of 4.
#           This script refuses an array that does not start at 0 unless SHARDS is given.
#   The binary is ${RSEM:-rsem}: set RSEM=/path/to/rsem (sbatch --export=ALL,RSEM=...) if it
#   is not on PATH. Each task uses --threads ${SLURM_CPUS_PER_TASK:-1}.
#
# Examples:
#   sbatch --array=0-3 --cpus-per-task=4 experiments/slurm/sweep.sbatch experiments/paper.yaml /shared/paper
#   rsem status /shared/paper                    # committed / missing (by shard) / duplicated
#   sbatch --array=2 --cpus-per-task=4 experiments/slurm/sweep.sbatch experiments/paper.yaml /shared/paper 4
#
# Sizing N: few tasks, each holding many packs. A pack is up to 16 agents (same
# configuration but seed and beta) trained together in SIMD lanes; rsem keeps >= 4 packs per
# thread for work stealing, so a task uses 16-lane packs only when it holds >= 64 runs per
# thread, and narrower packs below that (1-lane packs run at about half the env-steps/s per
# thread of 16-lane ones). E.g. the 300-run paper grid: 2-4 tasks of 2-8 CPUs; 30 000 runs:
# 64 tasks. More tasks only add start-up, scheduling and commit overhead.
#
# Requeue-safe: a task (re)run skips the runs already committed in DIR, so requeued,
# preempted, cancelled-and-resubmitted or even overlapping tasks never duplicate a row:
# every commit happens under an exclusive OS lock (flock) on DIR/.lock and re-reads the
# manifest first. DIR must therefore be on a filesystem where flock works across the
# nodes that run the tasks (local disk for a single node; NFSv4, Lustre/GPFS with flock
# enabled for several). A task killed mid-way (scancel, time limit, node failure) loses only
# its uncommitted runs; `rsem status DIR` lists what is missing, by shard, with the commands
# that complete it. Output: rsem-<jobid>_<task>.out in the submission directory (appended
# on requeue).
set -euo pipefail

if (($# < 2 || $# > 3)); then
  echo "usage: sbatch [--array=0-N%K] [--cpus-per-task=C] sweep.sbatch GRID DIR [SHARDS]" >&2
  exit 2
fi
grid=$1
dir=$2
rsem=${RSEM:-rsem}
threads=${SLURM_CPUS_PER_TASK:-1}

shard_args=()
if [[ -n ${SLURM_ARRAY_TASK_ID:-} ]]; then
  task=$SLURM_ARRAY_TASK_ID
  if (($# == 3)); then
    shards=$3
    if ! [[ $shards =~ ^[1-9][0-9]*$ ]]; then
      echo "sweep.sbatch: SHARDS must be a positive integer, got '$shards'" >&2
      exit 2
    fi
  else
    if [[ ${SLURM_ARRAY_TASK_MIN:-0} != 0 ]]; then
      echo "sweep.sbatch: array ${SLURM_ARRAY_JOB_ID:-?} starts at task ${SLURM_ARRAY_TASK_MIN}," \
           "so the shard count cannot be inferred (a resubmission?): pass SHARDS," \
           "e.g. sbatch --array=$task sweep.sbatch $grid $dir N" >&2
      exit 2
    fi
    shards=$((SLURM_ARRAY_TASK_MAX + 1))
  fi
  if ((task >= shards)); then
    echo "sweep.sbatch: task $task is not a shard of $shards (need task < SHARDS)" >&2
    exit 2
  fi
  shard_args=(--shard "$task/$shards")
  what="shard $task/$shards"
else
  # not an array task (e.g. `bash sweep.sbatch GRID DIR` on a workstation): the whole grid
  task=-
  what="the whole grid (not an array task)"
fi

echo "sweep.sbatch: host $(hostname) job ${SLURM_JOB_ID:-none} array ${SLURM_ARRAY_JOB_ID:-none} task $task" \
     "restart ${SLURM_RESTART_COUNT:-0}"
echo "sweep.sbatch: $what of $grid into $dir, $threads thread(s), binary $rsem"
echo "sweep.sbatch: start $(date -Is)"
t0=$SECONDS
rc=0
"$rsem" run "$grid" --out "$dir" "${shard_args[@]}" --threads "$threads" || rc=$?
echo "sweep.sbatch: end $(date -Is) after $((SECONDS - t0)) s, rsem exit $rc"
exit "$rc"
