#!/usr/bin/env bash
# `rig sweep` as a Slurm array job: one array task per shard (README, "Robustness
# sweeps", "Across machines"). The array's indices are the shards: --array=0-(N-1).
#
#   jobid=$(sbatch --parsable --array=0-15 deploy/sweeps/slurm.sbatch deploy/sweeps/robustness.toml runs/sweep/robustness)
#   sbatch --dependency=afterok:$jobid --wrap 'rig sweep merge runs/sweep/robustness runs/sweep/robustness/shard-*'
#
# A task that was cut short resumes where it stopped when it is run again (sbatch the
# same array index). RIG names the rig binary (default: rig on PATH).
#SBATCH --job-name=rig-sweep
#SBATCH --cpus-per-task=4
#SBATCH --time=01:00:00
#SBATCH --output=rig-sweep-%A_%a.log
set -euo pipefail
file=${1:?usage: sbatch --array=0-N-1 slurm.sbatch SWEEP_FILE OUT_DIR}
out=${2:?usage: sbatch --array=0-N-1 slurm.sbatch SWEEP_FILE OUT_DIR}
n=${SLURM_ARRAY_TASK_COUNT:?run as an array job: sbatch --array=0-N-1}
k=$((SLURM_ARRAY_TASK_ID - ${SLURM_ARRAY_TASK_MIN:-0}))
exec "${RIG:-rig}" sweep "$file" --shard "$k/$n" --jobs "${SLURM_CPUS_PER_TASK:-0}" --out "$out/shard-$k"
