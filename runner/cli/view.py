"""``mbappe view RUN_DIR... [--out DIR]``: the run viewer, a static HTML site (no server) with an
index of every scenario and an animated replay per scenario (``reports/viewer``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mbappe.errors import MbappeError


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "view", help="static HTML viewer of run folders: index + animated replays, side by side",
        description="Write a self-contained static site (open index.html from disk, no server): an index of "
                    "every scenario of the runs (type, map, score and metrics per planner; sortable, "
                    "filterable) and one page per scenario with an animated bird's-eye replay of every "
                    "planner side by side, first-failure markers and timelines of the metrics' quantities "
                    "(with --video: a GIF of one scenario instead).")
    parser.add_argument("run_dirs", nargs="+", metavar="RUN_DIR")
    parser.add_argument("--out", help="output folder (default: RUN_DIR/viewer of the first run)")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    parser.add_argument("--scenario", action="append", default=[], metavar="ID",
                        help="only this scenario (repeatable)")
    parser.add_argument("--no-tree", action="store_true",
                        help="leave out MBAPPE's tree even when the run stored it (MBAPPE_RECORD_TREE=1)")
    parser.add_argument("--video", action="append", default=[], metavar="ID",
                        help="write OUT/<ID>.gif, the bird's-eye replay of the runs side by side, instead of "
                             "the site (repeatable)")
    parser.add_argument("--fps", type=float, default=10.0,
                        help="GIF frames per second (default 10: real time)")
    parser.add_argument("--video-size", default="960x480", metavar="WxH",
                        help="GIF size in px (default 960x480)")
    parser.add_argument("--video-every", type=int, default=1, metavar="N",
                        help="GIF: every N-th tick (default 1)")
    parser.set_defaults(func=handle)


def handle(args: argparse.Namespace) -> int:
    from reports.viewer import build_site

    check_sources(args)
    out = Path(args.out) if args.out else Path(args.run_dirs[0]) / "viewer"
    if args.video:
        return _videos(args, out)
    result = build_site(args.run_dirs, out, jobs=max(1, args.jobs), with_tree=not args.no_tree,
                        scenarios=args.scenario or None)
    if args.scenario and result["pages"] == 0:
        raise MbappeError(f"none of the scenarios {', '.join(args.scenario)} is in these runs")
    print(f"viewer: {result['index']} ({result['pages']} scenario pages, {result['bytes'] / 1e6:.1f} MB, "
          f"largest page {result['largest_page_bytes'] / 1e3:.0f} kB, {result['seconds']:.1f} s)")
    for problem in result["unreadable"]:  # the site is whole; these replays are shown as unreadable
        print(f"mbappe: warning: {problem} (its replay is shown as unreadable)", file=sys.stderr)
    return 1 if result["unreadable"] else 0


def _videos(args: argparse.Namespace, out: Path) -> int:
    from reports.viewer.video import write_gif

    try:
        width, height = (int(v) for v in args.video_size.lower().split("x"))
    except ValueError:
        raise MbappeError(f"--video-size {args.video_size}: expected WxH in pixels, e.g. 960x480") from None
    if width < 100 or height < 100 or args.fps <= 0 or args.video_every < 1:
        raise MbappeError("--video-size needs at least 100x100 px, --fps > 0 and --video-every >= 1")
    for scenario_id in args.video:
        result = write_gif(args.run_dirs, scenario_id, out, fps=args.fps, size=(width, height),
                           every=args.video_every)
        print(f"video: {result['path']} ({result['frames']} frames at {args.fps:g} fps, "
              f"{result['bytes'] / 1e6:.2f} MB, {result['seconds']:.1f} s)")
    return 0


def check_sources(args: argparse.Namespace) -> None:
    """Before anything is written: --jobs, every RUN_DIR a run (a folder that is none, a damaged
    results table or row: named), and --scenario ids that the runs hold."""
    from reports.aggregate import load_sources

    if args.jobs < 1:
        raise MbappeError(f"--jobs must be at least 1, got {args.jobs}")
    runs = load_sources(args.run_dirs)
    from mbappe.paths import writable_dir

    writable_dir(Path(args.out) if args.out else Path(args.run_dirs[0]) / "viewer", "viewer", create=False)
    ids = {str(i) for run in runs if "scenario_id" in run.rows for i in run.rows["scenario_id"]}
    if args.scenario and not ids & set(args.scenario):
        raise MbappeError(f"none of the scenarios {', '.join(args.scenario)} is in these runs")
