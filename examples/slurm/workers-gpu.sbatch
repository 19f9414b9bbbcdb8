#!/bin/bash
# autorl workers on GPU nodes: as workers.sbatch (read it first), one GPU per array task. SAC
# trains on the GPU (the worker's --device auto picks CUDA for SAC, the CPU for PPO); a few CPUs
# per task keep the environments and the evaluations fed.
#
#   export AUTORL_SERVER=http://login1:8765
#   export AUTORL_TOKEN_FILE=$HOME/.autorl/token
#   sbatch --partition=gpu examples/slurm/workers-gpu.sbatch
#
#SBATCH --job-name=autorl-gpu-workers
#SBATCH --array=0-3
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=4
#SBATCH --gpus-per-task=1
#SBATCH --time=12:00:00
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --output=autorl-gpu-worker-%A_%a.log
set -euo pipefail
: "${AUTORL_SERVER:?set AUTORL_SERVER to the URL of the service}"
export AUTORL_WORKER_ID="slurm-gpu-${SLURM_ARRAY_JOB_ID:-$SLURM_JOB_ID}_${SLURM_ARRAY_TASK_ID:-0}"
exec "${AUTORL_WORKER:-autorl-worker}" \
  --device auto \
  --torch-threads "${SLURM_CPUS_PER_TASK:-4}" \
  --outbox "${AUTORL_OUTBOX:-$PWD/autorl-outbox}" \
  "$@"
