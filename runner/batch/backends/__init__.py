"""Where the scenarios of a batch run: each back end is a file here implementing
``base.Backend`` (run these scenarios, yield each id as its row lands), named in ``BACKENDS``.

- ``local``: child processes on this machine (``local.LocalProcesses``), the default;
- ``ray``: Ray tasks on this machine or a cluster (``ray_tasks.RayTasks``).

Both run each scenario through ``runner.batch.worker`` (one child process per scenario), so a
row is the same whichever back end made it (timing aside). A new back end is a new file with a
class like these and a line in ``BACKENDS``.
"""

from __future__ import annotations

from mbappe.errors import MbappeError
from runner.batch.backends.base import Backend
from runner.batch.backends.local import LocalProcesses
from runner.batch.backends.ray_tasks import RayTasks

BACKENDS = {"local": LocalProcesses, "ray": RayTasks}


def make_backend(name: str, workers: int, address: str | None = None) -> Backend:
    if name not in BACKENDS:
        raise MbappeError(f"unknown back end '{name}' (choose from {', '.join(BACKENDS)})")
    if address and name != "ray":
        raise MbappeError("--address is for --backend ray")
    return RayTasks(workers, address) if name == "ray" else BACKENDS[name](workers)
