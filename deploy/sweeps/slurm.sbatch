#!/usr/bin/env bash
# `rig sweep` as a Slurm array job: one array task per shard (docs/src/sweeps.md,
# "Across machines"). The array's indices are the shards' K, and N, the number
# of shards, is the third argument:
#
#   jobid=$(sbatch --parsable --array=0-15 deploy/sweeps/slurm.sbatch deploy/sweeps/robustness.toml runs/sweep/robustness 16)
#   sbatch --dependency=afterok:$jobid --wrap "$(command -v rig) sweep merge runs/sweep/robustness runs/sweep/robustness/shard-*"
#
# A task that was cut short resumes where it stopped when it is run again: sbatch the
# same index with the same N (`sbatch --array=5 deploy/sweeps/slurm.sbatch FILE OUT 16`).
# Each task runs --jobs = its CPUs: 2 here; give your nodes' count on sbatch's command
# line (`sbatch --cpus-per-task=8 ...`, which overrides the line below), else a task
# asking for more CPUs than a node has pends for ever (reason PartitionConfig).
# RIG names the rig binary (default: rig on PATH; the merge's --wrap above names it by
# its full path, as a job's PATH may not hold it).
#SBATCH --job-name=rig-sweep
#SBATCH --cpus-per-task=2
#SBATCH --time=01:00:00
#SBATCH --output=rig-sweep-%A_%a.log
set -euo pipefail
usage="usage: sbatch --array=0-<N-1> slurm.sbatch SWEEP_FILE OUT_DIR N"
file=${1:?$usage}
out=${2:?$usage}
n=${3:?$usage}
k=${SLURM_ARRAY_TASK_ID:?run as an array job: $usage}
case "$n" in '' | *[!0-9]*) echo "N must be a number of shards, not '$n'; $usage" >&2; exit 2 ;; esac
if [ "$k" -ge "$n" ]; then
  echo "array index $k is no shard of $n (the indices are 0 to $((n - 1))); $usage" >&2
  exit 2
fi
exec "${RIG:-rig}" sweep "$file" --shard "$k/$n" --jobs "${SLURM_CPUS_PER_TASK:-0}" --out "$out/shard-$k"
