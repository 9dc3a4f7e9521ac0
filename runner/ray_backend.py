"""The Ray back end of ``mbappe run --backend ray [--address ADDR]`` (``pip install 'mbappe-sumo[cluster]'``).

One Ray task per scenario. Inside the task the scenario still runs in a child process, exactly
as on the local back end (``runner.batch._worker``: forkserver child, one libsumo simulation per
process), so a planner or SUMO that segfaults or is killed kills only that child: the task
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
from pathlib import Path
from typing import Any

from mbappe.errors import MbappeError


def check_ray() -> None:
    try:
        import ray  # noqa: F401
    except ImportError:
        raise MbappeError("--backend ray needs Ray: pip install 'mbappe-sumo[cluster]' "
                          "(or: pip install ray)") from None


def rss_kb(pid: int | str = "self") -> int:
    """Resident set size of a process from /proc (0 where /proc is not there)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def scenario_task(scenario, spec) -> dict[str, Any]:
    """Run one scenario in a child process (as the local back end does) into a temporary folder;
    return its row file and history files as bytes."""
    from runner import batch

    rss_before = rss_kb()
    with tempfile.TemporaryDirectory(prefix="mbappe-ray-") as tmp:
        process = batch._context().Process(target=batch._worker, args=(scenario, spec, tmp),
                                           name=f"mbappe-{scenario.scenario_id}")
        try:
            process.start()
            process.join()
            died = None if (Path(tmp) / "rows" / f"{scenario.scenario_id}.json").exists() else \
                batch._death_message(process.exitcode)
        except Exception as exc:  # no child (fork failed): a failed row, as on the local back end
            died = f"WorkerDied: could not start the worker process: {type(exc).__name__}: {exc}"
        row_path = Path(tmp) / "rows" / f"{scenario.scenario_id}.json"
        if died is not None:
            row = batch._base_row(scenario, spec)
            row["error"] = died
            batch.write_json_atomic(row_path, row)
        history = Path(tmp) / "histories" / scenario.scenario_id
        files = {p.name: p.read_bytes() for p in sorted(history.iterdir()) if p.is_file()} \
            if history.is_dir() else {}
        return {"row": row_path.read_bytes(), "history": files, "node": socket.gethostname(),
                "pid": os.getpid(), "rss_kb_before": rss_before, "rss_kb_after": rss_kb()}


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
    started or joined it (then ``run_on_ray`` shuts it down at the end). MbappeError when Ray is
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
            ray.init(num_cpus=workers, include_dashboard=False, logging_level="warning", log_to_driver=False)
    except Exception as exc:  # noqa: BLE001 - no cluster there, bad address: the user's input
        raise MbappeError(f"cannot start or reach Ray{f' at {address}' if address else ''}: "
                          f"{_first_line(exc)}") from None
    return True


def run_on_ray(todo, spec, out: Path, workers: int, bar, address: str | None = None) -> None:
    """Run ``todo`` as Ray tasks, ``workers`` in flight at a time, writing each result as it comes.
    Without ``address``, Ray is started on this machine with ``workers`` CPUs."""
    import ray

    from runner import batch

    started_here = connect(address, workers)
    # max_retries=0: a lost task (its node died) becomes a failed row, which --retry-failed reruns;
    # Ray retrying on its own could run a scenario twice.
    task = ray.remote(num_cpus=1, max_retries=0)(scenario_task)
    queue = list(todo)
    pending: dict[Any, Any] = {}
    log = out / "ray_tasks.jsonl"
    try:
        while queue or pending:
            while queue and len(pending) < workers:
                scenario = queue.pop(0)
                pending[task.remote(scenario, spec)] = scenario
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            for ref in ready:
                scenario = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - the task itself was lost (node or Ray died)
                    row = batch._base_row(scenario, spec)
                    row["error"] = (f"WorkerDied: the Ray task was lost: {type(exc).__name__}: "
                                    f"{_first_line(exc)}")
                    result = {"row": json.dumps(batch._json_safe(row), indent=1).encode(), "history": {},
                              "node": "", "pid": 0, "rss_kb_before": 0, "rss_kb_after": 0}
                _write_result(out, scenario.scenario_id, result)
                with open(log, "a") as f:
                    f.write(json.dumps({"scenario_id": scenario.scenario_id, "node": result["node"],
                                        "pid": result["pid"], "rss_kb_before": result["rss_kb_before"],
                                        "rss_kb_after": result["rss_kb_after"],
                                        "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())})
                            + "\n")
                bar.update(1)
    except KeyboardInterrupt:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    finally:
        if started_here:
            ray.shutdown()
