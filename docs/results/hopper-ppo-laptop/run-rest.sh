#!/usr/bin/env bash
# The runs after the first, reordered while the first was running (23:46 UTC, before any of its
# results were in): seed 1 without early stopping comes second, so that the saving is measured
# even if the session ends before seeds 2 and 3 finish. Same settings as run.sh.
set -euo pipefail
cd "$(dirname "$0")/../../.."
export MUJOCO_GL=${MUJOCO_GL:-egl}
LOG=docs/results/hopper-ppo-laptop/runs.log
first=$1  # the pid of the first run, still going
while kill -0 "$first" 2>/dev/null; do sleep 10; done
start=$(date -u -d "$(awk '/start hopper-ppo-laptop-s1 /{print $1}' "$LOG")" +%s)
echo "$(date -u +%FT%TZ) done  hopper-ppo-laptop-s1 wall $(( $(date +%s) - start )) s" >> "$LOG"
run() {
  local name=$1; shift
  local t0; t0=$(date +%s)
  echo "$(date -u +%FT%TZ) start $name commit $(git rev-parse --short HEAD) $*" >> "$LOG"
  nice -n 19 .venv/bin/autorl run examples/laptop-hopper.toml --workers 2 --plain --name "$name" "$@" \
    > "docs/results/hopper-ppo-laptop/$name.out" 2>&1
  echo "$(date -u +%FT%TZ) done  $name wall $(( $(date +%s) - t0 )) s" >> "$LOG"
}
run hopper-ppo-laptop-s1-nostop --seed 1 --early-stopping none
run hopper-ppo-laptop-s2 --seed 2
run hopper-ppo-laptop-s3 --seed 3
