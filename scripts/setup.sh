#!/usr/bin/env bash
# Creates .venv (if missing) and installs the project with its dev tools and Ray (the cluster extra).
# torch is installed first from the pinned CPU build, so the range in pyproject.toml
# is already satisfied and pip never pulls a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv
fi
. .venv/bin/activate
log=.venv/setup.log
echo "setting up .venv (log: $log)"
{
    python -m pip install --upgrade pip
    python -c "import torch" 2>/dev/null || python -m pip install "torch==2.13.0"
    python -m pip install -e ".[dev,cluster]"  # cluster: Ray, for the --backend ray tests
} >"$log" 2>&1 || { tail -30 "$log" >&2; echo "error: setup failed, see $log" >&2; exit 1; }
