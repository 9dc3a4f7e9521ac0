#!/usr/bin/env bash
# The main job with a yardstick: set up, build the smoke scenarios, run MBAPPE, IDM and the log
# replay (the expert) on them in closed loop, write one report with the three side by side and
# the run viewer (animated replays). Outputs under runs/quickstart/. Rerunning reuses finished runs.
set -euo pipefail
cd "$(dirname "$0")/.."
started=$SECONDS
out=runs/quickstart
bash scripts/setup.sh
. .venv/bin/activate

echo
echo "== building the smoke scenarios..."
mbappe scenarios build --split smoke
echo "   smoke has ONE scenario per type (14 types, 14 scenarios): every per-type number below is a"
echo "   single scenario, a smoke test, not a comparison; val14 (280 scenarios, 20 per type) is the benchmark"
echo "   (mbappe scenarios build --split val14, see README)."

echo
step_started=$SECONDS
echo "== compiling the MCTS search (numba: about a minute the first time, cached afterwards)..."
python -c "from mbappe.mcts.warmup import warm_up; warm_up()"
echo "   done in $((SECONDS - step_started)) s"

run_planner() {
    local planner=$1 folder=$out/$1
    shift  # the rest: extra options of mbappe run
    if [ -f "$folder/results.parquet" ]; then
        echo "== $planner: already run, reusing $folder (delete it to run again)"
        return
    fi
    rm -rf "$folder"
    local step_started=$SECONDS rc=0
    echo "== closed loop: $planner on smoke (perfect tracking, non-reactive agents, 2 workers)..."
    mkdir -p "$out"
    # the progress bar and any error (stderr) stay on screen; the summary (stdout) goes to the log
    mbappe run --planner "$planner" --split smoke --controller perfect --workers 2 --out "$folder" \
        "$@" >"$folder.log" || rc=$?
    # exit 1: the batch finished but some scenario failed (a result, listed in the report)
    if [ "$rc" -gt 1 ]; then
        echo "error: mbappe run --planner $planner failed (exit $rc)" >&2
        exit "$rc"
    fi
    grep '^failed ' "$folder.log" || true
    python - "$folder.log" <<'PY' || true
import json, sys
line = [l for l in open(sys.argv[1]) if l.startswith("{")][-1]
s = json.loads(line)
score = s.get("mean_score_x100")
print(f"   {s.get('ok')} ok, {s.get('failed')} failed, mean score "
      + (f"{score:.1f} (x100, failed scenarios count 0)" if score is not None else "n/a"))
PY
    echo "   done in $((SECONDS - step_started)) s (log: $folder.log)"
}
run_planner mbappe --record-tree  # its search tree of every tick, for the viewer
run_planner idm
run_planner log_replay

echo
echo "== viewer: animated bird's-eye replays, the three planners side by side"
mbappe view "$out/mbappe" "$out/idm" "$out/log_replay" --out "$out/viewer" --jobs 2
echo
echo "== report: MBAPPE beside IDM and the expert (x100); each scenario row links to its replay"
mbappe report "$out/mbappe" "$out/idm" "$out/log_replay" --out "$out/report" --viewer "$out/viewer"
example=$(python -c "import pandas as pd; print(pd.read_parquet('$out/mbappe/results.parquet').sort_values('score')['scenario_id'].iloc[0])")
echo
echo "Done in $((SECONDS - started)) s."
echo "  report: $out/report/report.md (and report.html, plots: score_by_type.png, first_failures.png)"
echo "  viewer: $(pwd)/$out/viewer/index.html  (open it in a browser, no server needed)"
echo "Next, on MBAPPE's lowest-scoring smoke scenario ($example):"
echo "  mbappe scenarios show $example --plot scene.png        # the scenario"
echo "  mbappe explain --scenario $example --tick 30 --controller perfect --out explain/   # MBAPPE's tree at one tick"
echo "  mbappe export sumo $out/mbappe $example --out export/   # replay it in sumo-gui"
