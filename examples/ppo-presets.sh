#!/usr/bin/env bash
# The PPO presets measured against each other on the laptop budget (docs/rl.md, "presets"):
# the hand-tuned agent of each preset on the same 5 training seeds, Hopper-v5, 150k steps.
# Usage: bash examples/ppo-presets.sh [run folder root, default autorl-runs]
# Writes <root>/ppo-preset-{default,paper}/report.json and prints HT's fitness per seed.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=${1:-autorl-runs}
for preset in default paper; do
  /usr/bin/time -f "ppo-preset-$preset: %e s wall" \
    autorl run "examples/ppo-preset-$preset.toml" --out "$ROOT/ppo-preset-$preset" --plain
done
python - "$ROOT" <<'PY'
import json, statistics, sys
from pathlib import Path

for preset in ("default", "paper"):
    report = json.loads((Path(sys.argv[1]) / f"ppo-preset-{preset}" / "report.json").read_text())
    values = [v for v in report["arms"]["ht"]["fitness_by_trial"] if v is not None]
    mean, std = statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else 0.0
    print(f"{preset:8s} HT distance over {len(values)} seeds: {mean:.3f} +- {std:.3f} m  {values}")
PY
