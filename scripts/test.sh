#!/usr/bin/env bash
# The test command: sets up .venv, lints, type-checks, and runs the whole suite. PostgreSQL is
# started by the test fixtures themselves (as the postgres user when run as root).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# The dashboard tests drive Debian's chromium (never a browser that Playwright downloads);
# tests/test_slurm.py starts a single-node Slurm cluster of its own (Debian's slurm-wlm, munge).
missing=()
[ -x /usr/bin/chromium ] || missing+=(chromium)
[ -x /usr/sbin/slurmctld ] && [ -x /usr/sbin/slurmd ] || missing+=(slurm-wlm)
[ -x /usr/sbin/munged ] || missing+=(munge)
if [ ${#missing[@]} -gt 0 ]; then
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}"
fi
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/mypy  # the package's folders ([tool.mypy] files)
.venv/bin/mypy tests bench  # apart: bench/worker.py and worker/ would both be module `worker`
export MUJOCO_GL=${MUJOCO_GL:-egl}
.venv/bin/python -m pytest "$@"
