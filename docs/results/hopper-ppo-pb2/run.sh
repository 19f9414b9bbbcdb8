#!/usr/bin/env bash
# One run of the PB2 comparison, as it is run: `bash docs/results/hopper-ppo-pb2/run.sh SEED`.
# The PBT comparison's run script, on this folder: the same workers, priority and copies.
set -euo pipefail
cd "$(dirname "$0")/../../.."
AUTORL_RESULT_DIR=docs/results/hopper-ppo-pb2 exec bash docs/results/hopper-ppo-pbt/run.sh "$@"
