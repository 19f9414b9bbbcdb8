#!/usr/bin/env bash
# The replication as it was run: three study seeds with early stopping, then the first seed again
# without it (to measure what stopping saved). Seeds and settings were fixed before any result.
# Each run writes autorl-runs/<name>/ (report.json, report.txt, plots/); the wall time and the
# commit go to runs.log beside this script.
set -euo pipefail
cd "$(dirname "$0")/../../.."
export MUJOCO_GL=${MUJOCO_GL:-egl}
LOG=docs/results/hopper-ppo-laptop/runs.log
run() {
  local name=$1; shift
  local t0; t0=$(date +%s)
  echo "$(date -u +%FT%TZ) start $name commit $(git rev-parse --short HEAD) $*" >> "$LOG"
  nice -n 19 .venv/bin/autorl run examples/laptop-hopper.toml --workers 2 --plain --name "$name" "$@" \
    > "docs/results/hopper-ppo-laptop/$name.out" 2>&1
  echo "$(date -u +%FT%TZ) done  $name wall $(( $(date +%s) - t0 )) s" >> "$LOG"
}
run hopper-ppo-laptop-s1 --seed 1
run hopper-ppo-laptop-s2 --seed 2
run hopper-ppo-laptop-s3 --seed 3
run hopper-ppo-laptop-s1-nostop --seed 1 --early-stopping none
