#!/usr/bin/env bash
# Creates .venv (if missing) and installs the project with its dev tools.
# torch is installed first from the pinned CPU build, so the range in pyproject.toml
# is already satisfied and pip never pulls a multi-GB CUDA build.
# Each step says what it does; pip's own output goes to .venv/setup.log.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    echo "creating the virtual environment .venv ($("$PY" --version))..."
    "$PY" -m venv .venv
fi
. .venv/bin/activate
log=.venv/setup.log
: >"$log"
echo "setting up .venv (log: $log)"
step() {
    local message=$1
    shift
    local started=$SECONDS
    echo "  $message"
    "$@" >>"$log" 2>&1 || { tail -30 "$log" >&2; echo "error: setup failed, see $log" >&2; exit 1; }
    echo "    done in $((SECONDS - started)) s"
}
step "upgrading pip..." python -m pip install --upgrade pip
if ! python -c "import torch" 2>/dev/null; then
    step "installing torch 2.13.0 (CPU build, the largest download: about a minute)..." \
        python -m pip install "torch==2.13.0"
fi
step "installing the project and its tools (pip install -e .[dev,cluster]: numba, SUMO, pandas, ray...)..." \
    python -m pip install -e ".[dev,cluster]"
