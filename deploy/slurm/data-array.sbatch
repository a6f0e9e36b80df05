#!/usr/bin/env bash
# The data stages of one ssil pipeline run (simulation or reading, odometry, pseudo labels,
# frames), sharded over a Slurm job array: array task i runs `ssil pipeline --shard i/N`, where N
# is SSIL_SHARDS (default: the array's size, for an array 0..N-1). Every task writes into the
# same run directory on a shared filesystem. To redo some shards, resubmit just their indices
# with SSIL_SHARDS set to the run's count (sbatch --array=3,7 with SSIL_SHARDS=16).
#
#   sbatch --array=0-7 --export=ALL,SSIL=/opt/ssil/bin/ssil,SSIL_RUN_DIR=/shared/runs/exp1 \
#          deploy/slurm/data-array.sbatch
#
# SSIL_ARGS adds arguments to every shard (the same for all of them, for example
# "--preset paper --config exp1.toml" or "--dataset nuscenes --root /shared/nuscenes"). Then
# submit train-report.sbatch with --dependency=afterok:<this job> (submit.sh does both).
#SBATCH --job-name=ssil-data
#SBATCH --cpus-per-task=2
#SBATCH --output=ssil-data-%A_%a.log
set -euo pipefail
: "${SSIL:=ssil}"
: "${SSIL_RUN_DIR:?set SSIL_RUN_DIR to the run directory on the shared filesystem}"
: "${SLURM_ARRAY_TASK_ID:?submit this script as an array job (sbatch --array=0-N)}"
count=${SSIL_SHARDS:-${SLURM_ARRAY_TASK_COUNT:?set SSIL_SHARDS to the shard count of the run}}
index=$SLURM_ARRAY_TASK_ID
export RAYON_NUM_THREADS=${SLURM_CPUS_PER_TASK:-2}
# shellcheck disable=SC2086 # SSIL_ARGS is a list of arguments
exec "$SSIL" pipeline --out-dir "$SSIL_RUN_DIR" --shard "$index/$count" ${SSIL_ARGS:-}
