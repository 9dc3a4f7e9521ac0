"""The Ray back end across nodes, and a node lost mid-run: ``python -m runner.faults.ray_nodes``.

Starts a Ray cluster of two nodes on this machine (``ray.cluster_utils.Cluster``: a head and a
second node, each its own raylet and object store, ``--cpus-per-node`` CPUs each), then:

1. runs ``mbappe run --backend ray --address <cluster>`` on the split into ``OUT/ray`` and
   compares it with the local back end's run of the same scenarios (``OUT/local``, run first);
2. runs it again into ``OUT/ray-lost`` and removes the second node once ``--kill-after`` rows
   exist: the scenarios that were running on it must become failed rows that name the lost task,
   and the batch must go on with the head alone;
3. ``--retry-failed`` on ``OUT/ray-lost`` with the head alone; then every row is ok and the run
   equals the local one (``mbappe compare``).

Prints one JSON line per step and exits 0 only when all three hold.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path


def _mbappe(*args: str) -> list[str]:
    return [sys.executable, "-m", "runner", *args]


def _run_args(args, out: Path, backend: str, address: str | None = None) -> list[str]:
    cmd = ["run", "--planner", args.planner, "--split", args.split, "--workers", str(args.workers),
           "--out", str(out), "--no-progress", "--backend", backend]
    if args.limit:
        cmd += ["--limit", str(args.limit)]
    if args.max_ticks:
        cmd += ["--max-ticks", str(args.max_ticks)]
    if args.cache_dir:
        cmd += ["--cache-dir", args.cache_dir]
    if address:
        cmd += ["--address", address]
    return _mbappe(*cmd)


def _compare(a: Path, b: Path) -> dict:
    done = subprocess.run(_mbappe("compare", str(a), str(b), "--ignore", "code_version"),
                          capture_output=True, text=True)
    summary = json.loads(done.stdout.splitlines()[0]) if done.stdout else {}
    return {**summary, "first_differences": done.stdout.splitlines()[1:4]}


def _failed_rows(out: Path) -> list[dict]:
    rows = [json.loads(p.read_text()) for p in sorted((out / "rows").glob("*.json"))]
    return [{"scenario_id": r["scenario_id"], "error": r["error"]} for r in rows if r["status"] != "ok"]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m runner.faults.ray_nodes",
                                     description=__doc__.split("\n\n")[0], allow_abbrev=False)
    parser.add_argument("--out", required=True, metavar="DIR")
    parser.add_argument("--planner", default="idm")
    parser.add_argument("--split", default="smoke")
    parser.add_argument("--limit", type=int, default=None)
    parser.add_argument("--max-ticks", type=int, default=None)
    parser.add_argument("--workers", type=int, default=2, help="tasks in flight (one per CPU of the cluster)")
    parser.add_argument("--cpus-per-node", type=int, default=1)
    parser.add_argument("--kill-after", type=int, default=3, metavar="N",
                        help="remove the second node once N rows of the lost-node run exist")
    parser.add_argument("--kill-delay", type=float, default=1.0, metavar="S",
                        help="then wait S seconds, so that the second node is mid-task (a task not "
                             "started yet is only rescheduled, not lost)")
    parser.add_argument("--cache-dir", default=None)
    args = parser.parse_args(argv)
    from ray.cluster_utils import Cluster

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ok = True
    if (out / "local" / "results.parquet").exists():  # a finished local run: kept (rerunning costs minutes)
        print(json.dumps({"step": "local", "reused": str(out / "local")}), flush=True)
    else:
        local = subprocess.run(_run_args(args, out / "local", "local"), capture_output=True, text=True)
        print(json.dumps({"step": "local", "rc": local.returncode, "summary": local.stdout.splitlines()[:1]}),
              flush=True)
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": args.cpus_per_node})
    try:
        second = cluster.add_node(num_cpus=args.cpus_per_node)
        cluster.wait_for_nodes()
        address = cluster.address
        started = time.perf_counter()
        shutil.rmtree(out / "ray", ignore_errors=True)
        shutil.rmtree(out / "ray-lost", ignore_errors=True)
        whole = subprocess.run(_run_args(args, out / "ray", "ray", address), capture_output=True, text=True)
        log = (out / "ray" / "ray_tasks.jsonl").read_text().splitlines()
        nodes = {json.loads(line)["node_id"] for line in log}
        same = _compare(out / "local", out / "ray")
        ok &= whole.returncode == 0 and bool(same.get("identical_except_timing")) and len(nodes) == 2
        wall = round(time.perf_counter() - started, 1)
        print(json.dumps({"step": "ray, two nodes", "rc": whole.returncode, "wall_s": wall,
                          "task_nodes": len(nodes), "same_as_local": same}), flush=True)

        lost_out = out / "ray-lost"
        driver = subprocess.Popen(_run_args(args, lost_out, "ray", address), stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True)
        while driver.poll() is None and len(list((lost_out / "rows").glob("*.json"))) < args.kill_after:
            time.sleep(0.2)
        time.sleep(args.kill_delay)
        removed_at = len(list((lost_out / "rows").glob("*.json")))
        cluster.remove_node(second, allow_graceful=False)  # the node dies: raylet and workers killed
        stdout, _ = driver.communicate(timeout=1800)
        failed = _failed_rows(lost_out)
        lost_named = bool(failed) and all("Ray task was lost" in f["error"] or "WorkerDied" in f["error"]
                                          for f in failed)
        ok &= driver.returncode == 1 and lost_named
        print(json.dumps({"step": "second node removed mid-run", "rows_when_removed": removed_at,
                          "rc": driver.returncode, "failed": failed}), flush=True)

        retry = subprocess.run(_run_args(args, lost_out, "ray", address) + ["--retry-failed"],
                               capture_output=True, text=True)
        same = _compare(out / "local", lost_out)
        ok &= retry.returncode == 0 and bool(same.get("identical_except_timing"))
        print(json.dumps({"step": "--retry-failed, head only", "rc": retry.returncode,
                          "summary": retry.stdout.splitlines()[:1], "same_as_local": same}), flush=True)
    finally:
        cluster.shutdown()
    print(json.dumps({"ok": ok}))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
