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
# Strict editable mode: build/__editable__.*/ holds a tree of links to the source files, which
# mypy, IDEs and other tools can follow (the default mode's import hook is invisible to them).
# A new module or data file is linked on the next run of this script. setuptools reports the
# mode as a warning on every install; README.md says it instead.
.venv/bin/python -W "ignore:Editable installation:UserWarning" -m pip install -q -e ".[dev]" \
  --config-settings editable_mode=strict
