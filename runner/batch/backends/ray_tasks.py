"""The Ray back end of ``mbappe run --backend ray [--address ADDR]`` (``pip install 'mbappe-sumo[cluster]'``).

One Ray task per scenario. Inside the task the scenario still runs in a child process, exactly
as on the local back end (``runner.batch.worker``: forkserver child, one libsumo simulation
per process), so a planner or SUMO that segfaults or is killed kills only that child: the task
itself returns the same ``WorkerDied`` row the local back end writes, and the Ray worker goes on
to its next task. The task returns the row file's bytes and the history files' bytes; the driver
writes them into the run folder (so cluster nodes need no shared run folder, only the scenario
cache at the same path and the project installed). Rows are therefore byte-identical to the
local back end's except the timing columns, and ``--resume`` / ``--retry-failed`` work the same.

Each finished task is also logged in ``DIR/ray_tasks.jsonl`` (scenario, node, Ray worker pid and
its RSS before and after the task: the soak checks that it stays flat).
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mbappe.errors import MbappeError
from runner.batch.spec import base_row, json_safe, row_path, write_failed_row
from runner.batch.worker import finish_child, process_context, rss_kb, start_child


def check_ray() -> None:
    try:
        import ray  # noqa: F401
    except ImportError:
        raise MbappeError("--backend ray needs Ray: pip install 'mbappe-sumo[cluster]' "
                          "(or: pip install ray)") from None


def scenario_task(scenario, spec) -> dict[str, Any]:
    """Run one scenario in a child process (as the local back end does) into a temporary folder;
    return its row file and history files as bytes."""
    rss_before = rss_kb()
    with tempfile.TemporaryDirectory(prefix="mbappe-ray-") as tmp:
        try:
            process = start_child(process_context(), scenario, spec, Path(tmp))
            if process is not None:
                finish_child(process, scenario, spec, Path(tmp))
        except Exception as exc:  # no child (fork failed): a failed row, as on the local back end
            write_failed_row(Path(tmp), scenario, spec,
                             f"WorkerDied: could not start the worker process: {type(exc).__name__}: {exc}")
        history = Path(tmp) / "histories" / scenario.scenario_id
        files = {p.name: p.read_bytes() for p in sorted(history.iterdir()) if p.is_file()} \
            if history.is_dir() else {}
        return {"row": row_path(Path(tmp), scenario.scenario_id).read_bytes(), "history": files,
                "node": socket.gethostname(), "node_id": _ray_node_id(), "pid": os.getpid(),
                "rss_kb_before": rss_before, "rss_kb_after": rss_kb()}


def _ray_node_id() -> str:
    """The Ray node the task ran on (several nodes may share one host name)."""
    try:
        import ray

        return ray.get_runtime_context().get_node_id()
    except Exception:  # noqa: BLE001 - outside a Ray task (tests call scenario_task directly)
        return ""


def _write_result(out: Path, scenario_id: str, result: dict[str, Any]) -> None:
    """History first, then the row (the row is what marks a scenario finished), both atomically."""
    if result["history"]:
        final = out / "histories" / scenario_id
        tmp = final.with_name(f"{scenario_id}.tmp{os.getpid()}")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        for name, data in result["history"].items():
            (tmp / name).write_bytes(data)
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
    row = out / "rows" / f"{scenario_id}.json"
    row.parent.mkdir(parents=True, exist_ok=True)
    tmp_row = row.with_name(f".{row.name}.tmp{os.getpid()}")
    tmp_row.write_bytes(result["row"])
    os.replace(tmp_row, row)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _check_reachable(address: str) -> None:
    """A TCP connect to ``host:port`` first: ray.init retries an unreachable address for minutes."""
    target = address.split("://", 1)[-1]
    if address in ("auto", "local") or ":" not in target:
        return
    host, _, port = target.rpartition(":")
    try:
        with socket.create_connection((host, int(port)), timeout=5.0):
            pass
    except (OSError, ValueError) as exc:
        raise MbappeError(f"cannot reach Ray at {address} ({exc}); start the cluster with `ray start "
                          f"--head` or leave --address out to run Ray on this machine") from None


def connect(address: str | None, workers: int) -> bool:
    """Start Ray on this machine (``workers`` CPUs) or join ``address``; True when this call
    started or joined it (then ``RayTasks.run`` shuts it down at the end). MbappeError when Ray is
    missing or the cluster cannot be reached."""
    check_ray()
    import ray

    if ray.is_initialized():
        return False
    if address:
        _check_reachable(address)
    try:
        if address:
            ray.init(address=address, logging_level="warning", log_to_driver=False)
        else:
            # address="local": a new instance here, never a cluster that happens to run on this machine
            ray.init(address="local", num_cpus=workers, include_dashboard=False, logging_level="warning",
                     log_to_driver=False)
    except Exception as exc:  # noqa: BLE001 - no cluster there, bad address: the user's input
        raise MbappeError(f"cannot start or reach Ray{f' at {address}' if address else ''}: "
                          f"{_first_line(exc)}") from None
    return True


class RayTasks:
    """One Ray task per scenario, ``workers`` in flight at a time; each result is written into the
    run folder as it comes. Without ``address``, Ray is started on this machine with ``workers``
    CPUs (and shut down at the end)."""

    name = "ray"

    def __init__(self, workers: int = 1, address: str | None = None):
        self.workers = workers
        self.address = address

    def run(self, todo, spec, out: Path) -> Iterator[str]:
        import ray

        started_here = connect(self.address, self.workers)
        # max_retries=0: a lost task (its node died) becomes a failed row, which --retry-failed
        # reruns; Ray retrying on its own could run a scenario twice.
        task = ray.remote(num_cpus=1, max_retries=0)(scenario_task)
        queue = list(todo)
        pending: dict[Any, Any] = {}
        log = out / "ray_tasks.jsonl"
        try:
            while queue or pending:
                while queue and len(pending) < self.workers:
                    scenario = queue.pop(0)
                    pending[task.remote(scenario, spec)] = scenario
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
                for ref in ready:
                    scenario = pending.pop(ref)
                    try:
                        result = ray.get(ref)
                    except Exception as exc:  # noqa: BLE001 - the task itself was lost (node or Ray died)
                        row = base_row(scenario, spec)
                        row["error"] = (f"WorkerDied: the Ray task was lost: {type(exc).__name__}: "
                                        f"{_first_line(exc)}")
                        result = {"row": json.dumps(json_safe(row), indent=1).encode(), "history": {},
                                  "node": "", "node_id": "", "pid": 0, "rss_kb_before": 0, "rss_kb_after": 0}
                    _write_result(out, scenario.scenario_id, result)
                    with open(log, "a") as f:
                        f.write(json.dumps({"scenario_id": scenario.scenario_id, "node": result["node"],
                                            "node_id": result["node_id"], "pid": result["pid"],
                                            "rss_kb_before": result["rss_kb_before"],
                                            "rss_kb_after": result["rss_kb_after"],
                                            "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                                          time.gmtime())}) + "\n")
                    yield scenario.scenario_id
        finally:  # interrupted: cancel what is still in flight
            for ref in pending:
                ray.cancel(ref, force=True)
            if started_here:
                ray.shutdown()
