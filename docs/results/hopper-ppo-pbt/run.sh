#!/usr/bin/env bash
# One run of the PBT comparison, as it is run: `bash docs/results/hopper-ppo-pbt/run.sh SEED`.
# The PB2 comparison runs this same script on its own folder (../hopper-ppo-pb2/run.sh sets
# AUTORL_RESULT_DIR): its experiment.toml, study names, runs/ and runs.log are that folder's.
# 10 local workers, so that every trial of every arm that may train at once does (HT 2, HP 2,
# AutoRL 2, PBT's 4 members): PBT's members then train side by side, as its rule assumes. The
# run folder's database is copied beside this script without the policies (runs/sSEED/), with
# report.json, the plots and the run's output; runs.log has the run's commit, machine and wall.
set -euo pipefail
cd "$(dirname "$0")/../../.."
SEED=$1
DIR=${AUTORL_RESULT_DIR:-docs/results/hopper-ppo-pbt}
NAME=$(basename "$DIR")
RUN=${AUTORL_PBT_RUN:-autorl-runs/$NAME}/s$SEED
export MUJOCO_GL=${MUJOCO_GL:-egl}
mkdir -p "$(dirname "$RUN")"
t0=$(date +%s)
echo "$(date -u +%FT%TZ) start seed $SEED commit $(git rev-parse --short HEAD) on $(hostname) ($(nproc) cores, $(lscpu | sed -n 's/^Model name: *//p'))" >> "$DIR/runs.log"
nice -n 19 .venv/bin/autorl run "$DIR/experiment.toml" --seed "$SEED" --name "$NAME-s$SEED" \
  --workers 10 --out "$RUN" --plain > "$RUN.out" 2>&1 || { echo "run failed: see $RUN.out" >&2; exit 1; }
OUT=$DIR/runs/s$SEED
mkdir -p "$OUT/plots"
.venv/bin/python - "$RUN/autorl.db" "$OUT/autorl.db" <<'PY'
import os, sqlite3, sys
src, dst = sys.argv[1], sys.argv[2]
con, out = sqlite3.connect(src), sqlite3.connect(dst + ".tmp")
con.backup(out)
con.close()
out.execute("DELETE FROM artifacts")  # policies and checkpoints stay in the run folder
out.execute("DELETE FROM checkpoints")
out.commit()
out.execute("VACUUM")
out.close()
os.replace(dst + ".tmp", dst)
PY
cp "$RUN/report.json" "$RUN/experiment.json" "$OUT/" && cp "$RUN"/plots/*.png "$OUT/plots/"
tail -n 60 "$RUN.out" > "$OUT/output.txt"
echo "$(date -u +%FT%TZ) done  seed $SEED wall $(( $(date +%s) - t0 )) s" >> "$DIR/runs.log"
