"""The interface every back end implements: run these scenarios, say each one as its row lands."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Protocol

from runner.batch.spec import BatchSpec
from sumo_scenarios.schema import Scenario


class Backend(Protocol):
    """Where the scenarios of a batch run. ``run`` yields each scenario id once that scenario's
    row (``rows/<id>.json``) and history are in ``out``: a scenario that fails, or whose worker
    dies, still yields, with a failed row. On KeyboardInterrupt (or when the generator is closed)
    a back end stops what it started before returning. The batch (``runner.batch.run``) owns
    everything else: the run folder, resume, the progress bar, results.parquet."""

    name: str

    def run(self, todo: list[Scenario], spec: BatchSpec, out: Path) -> Iterator[str]: ...
