#!/bin/bash
# autorl workers as one Slurm array job, for a service that runs elsewhere (a login or service
# node). Each array task is one autorl-worker; submit it by hand:
#
#   export AUTORL_SERVER=http://login1:8765         # where the workers reach the service
#   export AUTORL_TOKEN_FILE=$HOME/.autorl/token    # the token, in a file only you can read (0600)
#   sbatch examples/slurm/workers.sbatch            # 8 workers; --array=0-31 for 32
#
# sbatch hands your environment to the job (--export=ALL): the server's URL and the token
# file's path go with it, the token itself never shows on a command line, in squeue or in ps.
# The worker must be installed where the compute nodes see it (a shared virtual environment:
# activate it before sbatch, or set AUTORL_WORKER to its autorl-worker).
#
# Time limits and preemption are normal: Slurm sends SIGTERM, then SIGKILL after KillWait (30 s
# by default); the worker gives its trial back to the queue within a few seconds of the SIGTERM
# and exits, and --requeue brings a preempted task back to pick up work again.
#SBATCH --job-name=autorl-workers
#SBATCH --array=0-7
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=1
#SBATCH --time=04:00:00
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --output=autorl-worker-%A_%a.log
set -euo pipefail
: "${AUTORL_SERVER:?set AUTORL_SERVER to the URL of the service}"
# Each task its own id (kept across a requeue, so a requeued task reopens its own outbox). The
# outbox sits beside the logs: on a shared file system, what a task left is delivered by another.
export AUTORL_WORKER_ID="slurm-${SLURM_ARRAY_JOB_ID:-$SLURM_JOB_ID}_${SLURM_ARRAY_TASK_ID:-0}"
# exec: the worker is the batch step itself, so Slurm's SIGTERM reaches it.
exec "${AUTORL_WORKER:-autorl-worker}" \
  --device cpu \
  --torch-threads "${SLURM_CPUS_PER_TASK:-1}" \
  --outbox "${AUTORL_OUTBOX:-$PWD/autorl-outbox}" \
  "$@"
