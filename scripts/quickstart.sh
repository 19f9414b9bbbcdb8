#!/usr/bin/env bash
# The main job: set up .venv, then run the quick experiment (Hopper-v5, PPO; HT vs HP vs AutoRL)
# on this machine with the embedded service and one worker per core, and print the comparison.
# Arguments go to `autorl run` (e.g. another experiment file, --workers N, --server URL).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL=${MUJOCO_GL:-egl}
if [ $# -eq 0 ]; then set -- examples/quick.toml; fi
exec .venv/bin/autorl run "$@"
