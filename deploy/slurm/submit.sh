#!/usr/bin/env bash
# Submits one sharded ssil pipeline run: the data stages as an array of SHARDS tasks, then the
# training and report once every task has succeeded. Prints the two job ids.
#
#   SSIL=/opt/ssil/bin/ssil SSIL_RUN_DIR=/shared/runs/exp1 SSIL_ARGS="--preset quick" \
#     deploy/slurm/submit.sh 8
#
# Extra sbatch options (partition, account, time) go in SBATCH_OPTS, for example
# SBATCH_OPTS="--partition=cpu --time=02:00:00".
set -euo pipefail
shards=${1:?usage: submit.sh SHARDS}
case $shards in '' | *[!0-9]* | 0) echo "submit.sh: SHARDS must be a positive number, not '$shards'" >&2; exit 2 ;; esac
: "${SSIL_RUN_DIR:?set SSIL_RUN_DIR to the run directory on the shared filesystem}"
here=$(cd "$(dirname "$0")" && pwd)
# shellcheck disable=SC2086 # SBATCH_OPTS is a list of options
data=$(SSIL_SHARDS=$shards sbatch --parsable ${SBATCH_OPTS:-} --array=0-$((shards - 1)) --export=ALL \
  "$here/data-array.sbatch")
data=${data%%;*}
# shellcheck disable=SC2086
train=$(sbatch --parsable ${SBATCH_OPTS:-} --dependency=afterok:"$data" --kill-on-invalid-dep=yes \
  --export=ALL "$here/train-report.sbatch")
echo "data array job $data ($shards shards), training and report job ${train%%;*}"
