"""``mbappe export sumo RUN_DIR SCENARIO_ID --out DIR``: a SUMO configuration that replays a
closed-loop run in sumo-gui (``runner/export/sumo.py``)."""

from __future__ import annotations

import argparse
import json


def register(subparsers) -> None:
    parser = subparsers.add_parser("export", help="export a closed-loop run to other tools (sumo)")
    sub = parser.add_subparsers(dest="export", metavar="FORMAT")
    sub.required = True
    sumo = sub.add_parser(
        "sumo", help="a .sumocfg that replays one scenario of a run in sumo-gui",
        description="Write a SUMO configuration that replays the closed-loop run of one scenario: the ego "
                    "and the agents as driven, the traffic lights as seen (a static program of the "
                    "observed states), the ego highlighted (red, tracked). Exact replay: python "
                    "DIR/replay.py (TraCI, sumo-gui; --nogui --check compares every position); SUMO alone, "
                    "approximate (lane-snapped fcd-replay): sumo-gui -c DIR/replay.sumocfg")
    sumo.add_argument("run_dir", metavar="RUN_DIR")
    sumo.add_argument("scenario_id", metavar="SCENARIO_ID")
    sumo.add_argument("--out", required=True, metavar="DIR")
    sumo.set_defaults(func=handle_sumo)


def handle_sumo(args: argparse.Namespace) -> int:
    from mbappe.paths import writable_dir
    from runner.export.sumo import export_sumo

    writable_dir(args.out, "export", create=False)  # a file in its place: one line naming it
    files = export_sumo(args.run_dir, args.scenario_id, args.out)
    print(json.dumps({k: str(v) for k, v in files.items()}))
    print(f"exact replay in sumo-gui: python {files['script']}   (--nogui --check: compare every position)")
    print(f"SUMO alone (fcd-replay device, lane-snapped, approximate): sumo-gui -c {files['config']}")
    return 0
