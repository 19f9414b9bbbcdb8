#!/usr/bin/env bash
# The test command: sets up .venv, lints, type-checks, and runs the whole suite. PostgreSQL is
# started by the test fixtures themselves (as the postgres user when run as root).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# The dashboard tests drive Debian's chromium (never a browser that Playwright downloads).
if [ ! -x /usr/bin/chromium ]; then
  apt-get update -qq && apt-get install -y -qq chromium
fi
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/mypy  # the installed package, autorl.* ([tool.mypy] packages)
.venv/bin/mypy tests bench  # files, apart: one run takes packages or files, not both
export MUJOCO_GL=${MUJOCO_GL:-egl}
.venv/bin/python -m pytest "$@"
