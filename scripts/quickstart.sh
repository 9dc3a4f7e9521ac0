#!/usr/bin/env bash
# The main job on the built-in default: set up, build the smoke scenarios, run MBAPPE on them
# in closed loop and write the nuPlan-metric report to runs/quickstart/report/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. .venv/bin/activate
mbappe scenarios build --split smoke
mbappe run --planner mbappe --split smoke --workers 2 --out runs/quickstart --resume
mbappe report runs/quickstart --out runs/quickstart/report
echo "report: runs/quickstart/report/report.md"
