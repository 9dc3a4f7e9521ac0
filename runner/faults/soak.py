"""Soak test of the batch runner: ``python -m runner.faults.soak --scenarios 1000 --backend both``.

Runs N scenarios (a built split repeated: copy k of scenario S is ``S~k~FAULT``, the same log and
window under another id) with an injected fault in about ``--fault-rate`` of them (raise, nan,
shape, timeout, SIGKILL, SIGSEGV, SUMO killed; ``SoakPlanner`` reads the fault from the id),
on each back end:

1. the *interrupted* run: the driver (``python -m runner.faults.soak drive``, one ``run_batch``) is
   SIGKILLed once when about half of the rows exist, then resumed (``resume=True``);
2. the *uninterrupted* run of the same scenarios into another folder;

then checks: N rows; every injected fault failed with its own cause and every other scenario ok;
every failure has an error; no scenario finished twice (each start is logged; only scenarios
in flight at the kill may start twice); resumed == uninterrupted (``mbappe compare``: rows
except timing columns, histories byte-identical); no process of the killed driver left; RSS
per worker flat (worker processes: RSS at their first and last tick; Ray workers: before and
after each task; the driver: sampled every 0.5 s). Prints one JSON summary line per back end
and exits 1 when a check fails.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from mbappe.types import Observation, PlannerContext, Trajectory
from runner.faults.planners import FaultPlanner

SOAK_FAULTS = ("raise", "nan", "shape", "slow", "kill", "segv", "sumo")
# the error text each injected fault must leave in its row
CAUSES = {"raise": "planner raised", "nan": "non-finite", "shape": "has shape", "slow": "PlannerTimeout",
          "kill": "killed by SIGKILL", "segv": "killed by SIGSEGV", "sumo": "SumoError"}


def _rss_kb() -> int:
    from runner.batch.worker import rss_kb

    return rss_kb()


class SoakPlanner(FaultPlanner):
    """FaultPlanner whose fault comes from the scenario id (``...~k~FAULT``), logging each start
    and the worker's RSS at its first and latest tick under ``log_dir``."""

    name = "soak"

    def __init__(self, log_dir: str, at_tick: int = 3, sleep_s: float = 1.0):
        super().__init__(fault="none", at_tick=at_tick, sleep_s=sleep_s)
        self.log_dir = Path(log_dir)
        self._rss: dict = {}

    def initialize(self, context: PlannerContext) -> None:
        super().initialize(context)
        tail = context.scenario_id.rsplit("~", 1)[-1]
        self.fault = tail if tail in SOAK_FAULTS else "none"
        self.scenario_id = context.scenario_id
        (self.log_dir / "starts").mkdir(parents=True, exist_ok=True)
        with open(self.log_dir / "starts" / f"{context.scenario_id}.log", "a") as f:  # O_APPEND: one line
            f.write(f"{os.getpid()} {time.time():.3f}\n")
        self._rss = {"scenario_id": context.scenario_id, "pid": os.getpid(), "t": time.time(),
                     "first_kb": _rss_kb()}
        self._write_rss()

    def _write_rss(self) -> None:
        folder = self.log_dir / "rss"
        folder.mkdir(parents=True, exist_ok=True)
        tmp = folder / f".{self.scenario_id}.{os.getpid()}"
        tmp.write_text(json.dumps(self._rss))
        os.replace(tmp, folder / f"{self.scenario_id}.json")

    def plan(self, observation: Observation) -> Trajectory:
        if observation.tick % 10 == 0 or observation.tick < 3:
            self._rss["last_kb"] = _rss_kb()
            self._rss["last_tick"] = int(observation.tick)
            self._write_rss()
        return super().plan(observation)


def soak_scenarios(split: str, count: int, fault_rate: float, cache_dir=None):
    """``count`` scenarios: the split repeated, one in round(1 / fault_rate) with a fault (the
    faults taken in turn)."""
    from sumo_scenarios.catalogue import load_split

    base = load_split(split, cache_dir=cache_dir)
    every = max(1, round(1.0 / fault_rate)) if fault_rate > 0 else 0
    out = []
    for i in range(count):
        scenario = base[i % len(base)]
        fault = SOAK_FAULTS[(i // every) % len(SOAK_FAULTS)] if every and i % every == every - 1 else "none"
        copy_id = f"{scenario.scenario_id}~{i // len(base)}~{fault}"
        out.append(dataclasses.replace(scenario, scenario_id=copy_id))
    return out


def _spec(args, log_dir: Path):
    from runner.batch.spec import BatchSpec
    from runner.loop.closed_loop import RunConfig

    return BatchSpec("runner.faults.soak:SoakPlanner", {"log_dir": str(log_dir), "sleep_s": 1.0},
                     RunConfig(max_ticks=args.max_ticks, planner_timeout=0.5, seed=args.seed),
                     metrics=not args.no_metrics)


def drive(args) -> int:
    """One run_batch over the soak scenarios (the process the soak kills)."""
    from runner.batch.run import run_batch

    scenarios = soak_scenarios(args.split, args.scenarios, args.fault_rate, args.cache_dir)
    out = Path(args.out)
    run_batch(scenarios, _spec(args, out.parent / f"{out.name}.logs"), out, workers=args.workers,
              resume=args.resume, progress=False, backend=args.backend)
    return 0


def _driver_cmd(args, out: Path, backend: str, resume: bool) -> list[str]:
    cmd = [sys.executable, "-m", "runner.faults.soak", "drive", "--out", str(out), "--backend", backend,
           "--scenarios", str(args.scenarios), "--split", args.split, "--workers", str(args.workers),
           "--fault-rate", str(args.fault_rate), "--seed", str(args.seed)]
    if args.max_ticks:
        cmd += ["--max-ticks", str(args.max_ticks)]
    if args.cache_dir:
        cmd += ["--cache-dir", str(args.cache_dir)]
    if args.no_metrics:
        cmd.append("--no-metrics")
    return cmd + (["--resume"] if resume else [])


def _run_driver(cmd, kill_at_rows: int | None, rows_dir: Path, samples: list, code: Path | None) -> dict:
    """Run a driver (from the ``code`` snapshot when given); SIGKILL it once ``kill_at_rows`` rows
    exist. Samples the driver's RSS."""
    from runner.batch.worker import rss_kb

    started = time.perf_counter()
    env = dict(os.environ)
    if code is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(code), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            cwd=code, env=env)
    info = {"killed": False}
    while proc.poll() is None:
        time.sleep(0.5)
        samples.append(rss_kb(proc.pid))
        if kill_at_rows is not None and not info["killed"]:
            rows = len(list(rows_dir.glob("*.json"))) if rows_dir.is_dir() else 0
            if rows >= kill_at_rows:
                info.update(killed=True, rows_at_kill=rows,
                            ids_at_kill=sorted(p.stem for p in rows_dir.glob("*.json")))
                os.kill(proc.pid, signal.SIGKILL)  # the driver only: its workers must follow by themselves
                proc.wait()
                killed_at = time.perf_counter()
                while _session_alive(proc.pid) and time.perf_counter() - killed_at < 20.0:
                    time.sleep(0.5)  # the forkserver exits, then its workers (PR_SET_PDEATHSIG)
                info["orphans_gone_after_s"] = round(time.perf_counter() - killed_at, 1)
                left = _session_processes(proc.pid)
                info["orphans_after_kill"] = sum(1 for n in left if not n.startswith(RAY_AGENTS))
                info["ray_agents_left_after_kill"] = sum(1 for n in left if n.startswith(RAY_AGENTS))
                if left:
                    os.killpg(proc.pid, signal.SIGKILL)  # the group this soak started
    output = proc.stdout.read().decode(errors="replace") if proc.stdout else ""
    info.update(rc=proc.returncode, wall_s=round(time.perf_counter() - started, 1),
                output_tail=output[-2000:])
    return info


# Ray 2.61's per-node agents outlive a SIGKILLed driver that started Ray itself (ray.init() with
# no address); they hold no scenario. Counted apart from the runner's own processes.
RAY_AGENTS = ("ray::DashboardAgent", "ray::RuntimeEnvAgent")


def _session_processes(sid: int) -> list[str]:
    """Command names of the live processes left in the session the driver led."""
    names = []
    for status in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = status.read_text()
            fields = text.rsplit(")", 1)[1].split()
            cmdline = (status.parent / "cmdline").read_bytes().split(b"\0")[0].decode(errors="replace")
        except (OSError, IndexError):
            continue
        if int(fields[3]) == sid and fields[0] != "Z":  # fields: state, ppid, pgrp, session; zombies done
            names.append(cmdline or text.split("(", 1)[1].split(")", 1)[0])
    return names


def _session_alive(sid: int) -> int:
    return sum(1 for name in _session_processes(sid) if not name.startswith(RAY_AGENTS))


def _cause(error: str) -> str:
    for fault, text in CAUSES.items():
        if text in error:
            return "timeout" if fault == "slow" else fault
    return "other"


def check(args, backend: str, interrupted: Path, reference: Path, kill: dict, timing: dict) -> dict:
    from runner.batch.compare import compare_runs
    from runner.batch.run import gather

    rows = gather(interrupted)
    injected = rows["scenario_id"].str.rsplit("~", n=1).str[-1]
    failed = rows[rows["status"] != "ok"]
    causes = failed["error"].map(_cause)
    expected_cause = injected[failed.index].map(lambda f: "timeout" if f == "slow" else f)
    logs = interrupted.parent / f"{interrupted.name}.logs"
    starts = {p.name[:-4]: len(p.read_text().splitlines()) for p in (logs / "starts").glob("*.log")}
    twice = sorted(i for i, n in starts.items() if n > 1)
    duplicates = [i for i in twice if i in set(kill.get("ids_at_kill", []))]  # finished, then run again
    rss = [json.loads(p.read_text()) for p in (logs / "rss").glob("*.json")]
    rss.sort(key=lambda r: r["t"])  # in start order: the first tenth against the last tenth
    tenth = max(1, len(rss) // 10)
    worker_start = max((r["first_kb"] for r in rss[:tenth]), default=0) / 1024
    worker_end = max((r.get("last_kb", r["first_kb"]) for r in rss[-tenth:]), default=0) / 1024
    # planner_options (and so options_hash) differ by log_dir only: each run logs into its own folder
    differences = compare_runs(interrupted, reference, ignore=("planner_options", "options_hash"))
    summary = {
        "backend": backend, "rows": len(rows), "expected_rows": args.scenarios,
        "ok": int((rows["status"] == "ok").sum()), "failed": len(failed),
        "failed_by_cause": {k: int(v) for k, v in causes.value_counts().sort_index().items()},
        "failed_without_error": int((failed["error"].str.len() == 0).sum()),
        "wrong_cause": int((causes != expected_cause).sum()),
        "ok_but_fault_injected": int(((rows["status"] == "ok") & (injected != "none")).sum()),
        "failed_without_fault": int(((rows["status"] != "ok") & (injected == "none")).sum()),
        "driver_killed_at_rows": kill.get("rows_at_kill"),
        "orphans_after_kill": kill.get("orphans_after_kill"),
        "orphans_gone_after_s": kill.get("orphans_gone_after_s"),
        "ray_agents_left_after_kill": kill.get("ray_agents_left_after_kill"),
        "started_twice": len(twice), "duplicates": len(duplicates),
        "resumed_equals_uninterrupted": not differences, "differences": differences[:5],
        "worker_rss_mb_first_tenth_max": round(worker_start, 1),
        "worker_rss_mb_last_tenth_max": round(worker_end, 1),
        **timing,
    }
    ray_log = interrupted / "ray_tasks.jsonl"
    if ray_log.exists():  # long-lived Ray workers: RSS before their first and after their last task
        tasks = [json.loads(line) for line in ray_log.read_text().splitlines() if line.strip()]
        first, last = {}, {}
        for t in tasks:
            if t["pid"]:
                first.setdefault(t["pid"], t["rss_kb_after"])
                last[t["pid"]] = t["rss_kb_after"]
        summary["ray_workers"] = len(first)
        summary["ray_worker_rss_mb_after_first_task_max"] = round(max(first.values(), default=0) / 1024, 1)
        summary["ray_worker_rss_mb_after_last_task_max"] = round(max(last.values(), default=0) / 1024, 1)
    growth = summary["worker_rss_mb_last_tenth_max"] - summary["worker_rss_mb_first_tenth_max"]
    summary["ok_overall"] = bool(
        summary["rows"] == args.scenarios and summary["failed_without_error"] == 0
        and summary["wrong_cause"] == 0
        and summary["ok_but_fault_injected"] == 0 and summary["failed_without_fault"] == 0
        and summary["duplicates"] == 0 and not differences and not kill.get("orphans_after_kill")
        and growth < 0.2 * max(summary["worker_rss_mb_first_tenth_max"], 1.0))
    return summary


def _snapshot(folder: Path) -> Path:
    """A frozen copy of the project's packages: the drivers run from it, so edits in the checkout
    during a long soak change neither the code under it nor its code_version (resume checks it)."""
    import shutil

    from runner.batch.runfolder import PACKAGES

    root = Path(__file__).resolve().parents[2]
    for package in PACKAGES:
        shutil.copytree(root / package, folder / package, ignore=shutil.ignore_patterns("__pycache__"))
    return folder


def soak(args) -> int:
    root = Path(args.out)
    if root.exists() and any(root.iterdir()):
        print(f"mbappe soak: error: {root} is not empty", file=sys.stderr)
        return 2
    backends = ["local", "ray"] if args.backend == "both" else [args.backend]
    code = None if args.no_snapshot else _snapshot(root / "code")
    all_ok = True
    for backend in backends:
        interrupted, reference = root / f"{backend}-interrupted", root / f"{backend}-uninterrupted"
        samples: list[int] = []
        t0 = time.perf_counter()
        kill = _run_driver(_driver_cmd(args, interrupted, backend, False), args.scenarios // 2,
                           interrupted / "rows", samples, code)
        resumed = _run_driver(_driver_cmd(args, interrupted, backend, True), None, interrupted / "rows",
                              samples, code)
        wall_interrupted = time.perf_counter() - t0
        ref_samples: list[int] = []
        t1 = time.perf_counter()
        plain = _run_driver(_driver_cmd(args, reference, backend, False), None, reference / "rows",
                            ref_samples, code)
        wall_reference = time.perf_counter() - t1
        plain_rss = [x for x in ref_samples if x]
        if resumed["rc"] != 0 or plain["rc"] != 0:
            print(resumed["output_tail"], plain["output_tail"], file=sys.stderr)
        nonzero = [s for s in samples if s]
        timing = {"wall_s_killed_plus_resumed": round(wall_interrupted, 1),
                  "wall_s_uninterrupted": round(wall_reference, 1),
                  # the uninterrupted driver's RSS a tenth into its run (imports done) and at its end
                  "driver_rss_mb_early": round(plain_rss[len(plain_rss) // 10] / 1024, 1)
                  if plain_rss else None,
                  "driver_rss_mb_end": round(plain_rss[-1] / 1024, 1) if plain_rss else None,
                  "driver_rss_mb_max": round(max(nonzero + plain_rss) / 1024, 1) if nonzero else None}
        summary = check(args, backend, interrupted, reference, kill, timing)
        summary["killed"] = kill["killed"]
        all_ok &= summary["ok_overall"] and kill["killed"]
        print(json.dumps(summary), flush=True)
    return 0 if all_ok else 1


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m runner.faults.soak",
                                     description=__doc__.split("\n\n")[0], allow_abbrev=False)
    parser.add_argument("command", nargs="?", choices=["soak", "drive"], default="soak")
    parser.add_argument("--out", required=True, help="empty folder for the runs")
    parser.add_argument("--scenarios", type=int, default=1000, metavar="N")
    parser.add_argument("--split", default="smoke")
    parser.add_argument("--backend", choices=["local", "ray", "both"], default="both")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--fault-rate", type=float, default=0.1)
    parser.add_argument("--max-ticks", type=int, default=None, help="ticks per scenario (default all 150)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cache-dir", default=None)
    parser.add_argument("--no-metrics", action="store_true", help="skip the nuPlan metrics (faster)")
    parser.add_argument("--no-snapshot", action="store_true",
                        help="run the drivers from the checkout instead of a frozen copy of it")
    parser.add_argument("--resume", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.scenarios < 1:
        parser.error("--scenarios must be at least 1")
    return drive(args) if args.command == "drive" else soak(args)


if __name__ == "__main__":
    sys.exit(main())
