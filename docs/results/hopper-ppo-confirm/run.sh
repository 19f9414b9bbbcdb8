#!/usr/bin/env bash
# One chunk of the confirmation, as it is run: at most K more trials (default 20) with 2 local
# workers under nice, then a compact copy of the study database (every trial and result, no
# policies) beside this script, and the chunk's start, end, commit and wall time in runs.log.
# The live run folder ($RUN, policies and logs included) is seeded from that copy when missing,
# so a fresh clone resumes where the last committed chunk ended.
set -euo pipefail
cd "$(dirname "$0")/../../.."
K=${1:-20}
DIR=docs/results/hopper-ppo-confirm
RUN=${AUTORL_CONFIRM_RUN:-autorl-runs/hopper-ppo-confirm}
export MUJOCO_GL=${MUJOCO_GL:-egl}
if [ ! -f "$RUN/autorl.db" ] && [ -f "$DIR/autorl.db" ]; then
  mkdir -p "$RUN" && cp "$DIR/autorl.db" "$RUN/autorl.db"
fi
mkdir -p "$RUN"
# A database from an older chunk's code: its schema brought up to this code's (a no-op if current).
if [ -f "$RUN/autorl.db" ]; then
  .venv/bin/autorl db upgrade --db "sqlite:///$RUN/autorl.db" > /dev/null
fi
t0=$(date +%s)
echo "$(date -u +%FT%TZ) start chunk of $K commit $(git rev-parse --short HEAD) on $(hostname) ($(nproc) cores, $(lscpu | sed -n 's/^Model name: *//p'))" >> "$DIR/runs.log"
nice -n 19 .venv/bin/autorl confirm "$DIR/confirm.toml" --workers 2 --out "$RUN" --plain \
  --max-trials "$K" >> "$RUN/chunks.out" 2>&1
done_count=$(.venv/bin/python - "$RUN/autorl.db" "$DIR/autorl.db" <<'PY'
import sqlite3, sys
src, dst = sys.argv[1], sys.argv[2]
con = sqlite3.connect(src)
out = sqlite3.connect(dst + ".tmp")
con.backup(out)
con.close()
out.execute("DELETE FROM artifacts")  # the policies stay in the run folder (MBs each chunk)
out.commit()
out.execute("VACUUM")
n = out.execute("SELECT count(*) FROM trials WHERE state = 'completed'").fetchone()[0]
out.close()
import os
os.replace(dst + ".tmp", dst)
print(n)
PY
)
echo "$(date -u +%FT%TZ) done  chunk: $done_count trials completed in all, wall $(( $(date +%s) - t0 )) s" >> "$DIR/runs.log"
if [ -f "$RUN/report.json" ]; then  # the last chunk: every trial done, the report written
  cp "$RUN/report.json" "$DIR/report.json" && mkdir -p "$DIR/plots" && cp "$RUN"/plots/*.png "$DIR/plots/"
  tail -n 12 "$RUN/chunks.out" > "$DIR/output.txt"
fi
