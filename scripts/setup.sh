#!/usr/bin/env bash
# Creates .venv with everything autorl needs (server, worker, reports, dev tools).
# torch is pinned to the CPU build first: an unpinned torch would pull a multi-GB CUDA build.
# On a GPU machine, install the CUDA torch you want before running this, or set AUTORL_TORCH.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q "${AUTORL_TORCH:-torch==2.13.0}"
.venv/bin/python -m pip install -q -e ".[dev]"
