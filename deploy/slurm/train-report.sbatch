#!/usr/bin/env bash
# Training, the open and closed loops and the report of an ssil pipeline run whose data stages
# data-array.sbatch made: the same `ssil pipeline` without --shard, which finds every shard's
# outputs in the stage cache and goes on. Submit it with --dependency=afterok:<array job>.
#SBATCH --job-name=ssil-train
#SBATCH --cpus-per-task=2
#SBATCH --output=ssil-train-%j.log
set -euo pipefail
: "${SSIL:=ssil}"
: "${SSIL_RUN_DIR:?set SSIL_RUN_DIR to the run directory on the shared filesystem}"
export RAYON_NUM_THREADS=${SLURM_CPUS_PER_TASK:-2}
# shellcheck disable=SC2086 # SSIL_ARGS is a list of arguments
exec "$SSIL" pipeline --out-dir "$SSIL_RUN_DIR" ${SSIL_ARGS:-}
