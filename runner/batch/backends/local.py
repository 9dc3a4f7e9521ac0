"""The default back end: one child process per running scenario, ``workers`` at a time, on this
machine (``runner.batch.worker``). The parent only waits on process sentinels, so a child that is
killed becomes a failed row and the batch goes on."""

from __future__ import annotations

from collections.abc import Iterator
from multiprocessing.connection import wait
from pathlib import Path
from typing import Any

from runner.batch.spec import BatchSpec
from runner.batch.worker import finish_child, process_context, start_child
from sumo_scenarios.schema import Scenario


class LocalProcesses:
    name = "local"

    def __init__(self, workers: int = 1):
        self.workers = workers

    def run(self, todo: list[Scenario], spec: BatchSpec, out: Path) -> Iterator[str]:
        ctx = process_context()
        running: dict[Any, tuple[Any, Scenario]] = {}
        queue = list(todo)
        try:
            while queue or running:
                while queue and len(running) < self.workers:
                    scenario = queue.pop(0)
                    process = start_child(ctx, scenario, spec, out)
                    if process is None:  # could not start: its failed row is written
                        yield scenario.scenario_id
                        continue
                    running[process.sentinel] = (process, scenario)
                for sentinel in wait(list(running), timeout=1.0):
                    process, scenario = running.pop(sentinel)
                    finish_child(process, scenario, spec, out)
                    yield scenario.scenario_id
        finally:  # interrupted (Ctrl-C, or the consumer stopped): stop the children still running
            for process, _ in running.values():
                process.terminate()
            for process, _ in running.values():
                process.join(5)
