#!/usr/bin/env bash
# Creates .venv with everything autorl needs (server, worker, reports, dev tools).
# torch goes first, pinned, as the CPU build: an unpinned torch from the default index is a
# multi-GB CUDA build. On a GPU machine, install the CUDA torch you want before running this, or
# set AUTORL_TORCH (a requirement for pip, e.g. "torch==2.13.0").
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
TORCH_PIN=torch==2.13.0
TORCH_CPU_INDEX=https://download.pytorch.org/whl/cpu
[ -x .venv/bin/python ] || "$PY" -m venv .venv
# pip's own output (and the warnings a machine's pip configuration makes it print, e.g. an
# extra index that lacks a package) goes to .venv/setup.log, shown whole only when a step fails:
# the quickstart's first screen is the experiment.
LOG=.venv/setup.log
: > "$LOG"
pip_install() {
  .venv/bin/python -W "ignore:Editable installation:UserWarning" -m pip install -q "$@" \
    >> "$LOG" 2>&1 || { cat "$LOG" >&2; echo "setup: pip install $* failed (above)" >&2; return 1; }
}
pip_install --upgrade pip

reachable() {  # a few seconds at most: an unreachable index must not stall the set-up
  .venv/bin/python -c "import sys, urllib.request; urllib.request.urlopen(sys.argv[1], timeout=5)" \
    "$1" 2>/dev/null
}
if [ -n "${AUTORL_TORCH:-}" ]; then
  pip_install "$AUTORL_TORCH"
  how="as AUTORL_TORCH asks ($AUTORL_TORCH)"
elif reachable "$TORCH_CPU_INDEX/torch/"; then
  pip_install --index-url "$TORCH_CPU_INDEX" "$TORCH_PIN"
  how="from PyTorch's CPU wheel index"
else
  pip_install "$TORCH_PIN"
  how="from the default index ($TORCH_CPU_INDEX was unreachable)"
fi
echo "setup: torch $(.venv/bin/python -c 'import importlib.metadata as m; print(m.version("torch"))') $how"

# Strict editable mode: build/__editable__.*/ holds a tree of links to the source files, which
# mypy, IDEs and other tools can follow (the default mode's import hook is invisible to them).
# A new module or data file is linked on the next run of this script. setuptools reports the
# mode as a warning on every install; README.md says it instead.
pip_install -e ".[dev]" --config-settings editable_mode=strict
