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
.venv/bin/mypy  # the installed package, autorl.* ([tool.mypy] packages)
.venv/bin/mypy tests bench  # files, apart: one run takes packages or files, not both
export MUJOCO_GL=${MUJOCO_GL:-egl}
# The suggestion algorithms' tests once more on another BLAS kernel: OpenBLAS's Sandybridge (AVX,
# no FMA, no AVX-512) rounds differently from the kernels of the processors developers and CI
# run, so a test whose outcome hangs on this processor's last bits fails here, not on the next.
if [ "$(uname -m)" = x86_64 ]; then
  OPENBLAS_CORETYPE=Sandybridge .venv/bin/python -m pytest -q -p no:cacheprovider \
    tests/test_designers.py tests/test_suggestions.py::test_a_batch_is_a_function_of_the_history
fi
# Three processes on two cores (pytest-xdist): run one at a time, the suite keeps the CPU only
# about a third busy (servers, workers and training wait on each other in child processes),
# and three take about two thirds of the time one does (README, Development). --dist loadfile
# keeps a file's tests in one process: a module's fixtures start once, and the Slurm cluster
# and the network namespaces (one file each) never run twice at once. Each process starts its
# own PostgreSQL cluster (tests/conftest.py), on a free port and in a folder of its own.
# AUTORL_TEST_WORKERS=0 runs it in this process (and `-n 0` after the script's name does too).
.venv/bin/python -m pytest -n "${AUTORL_TEST_WORKERS:-3}" --dist loadfile "$@"
