"""The run folder's guards: provenance (code, catalogue and options versions), the lock, and
reading rows back (corrupt rows named, not tracebacks). Used by ``runner.batch.run_batch``.

- ``code_version()``: a hash of the project's Python sources (mbappe, runner, sumo_scenarios,
  reports), so an edit is seen even without a commit; the git commit stays in run.json beside it.
- ``options_hash(...)``: what makes two rows comparable (planner, options, agents, controller,
  seed, time limit, max ticks).
- ``RunLock``: ``fcntl.flock`` on ``DIR/.lock``; the kernel drops it when the process dies
  (kill -9 included), so a killed run can be resumed at once while a live one is refused.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
from functools import lru_cache
from pathlib import Path
from typing import Any

from mbappe.errors import MbappeError

PACKAGES = ("mbappe", "runner", "sumo_scenarios", "reports")
PROVENANCE_COLUMNS = ["code_version", "catalogue_version", "options_hash"]
OPTION_KEYS = ("planner", "planner_options", "agents", "controller", "seed", "planner_timeout", "max_ticks")


@lru_cache(maxsize=1)
def code_version() -> str:
    """sha256 (16 hex) over the relative path and bytes of every .py file of the packages."""
    root = Path(__file__).resolve().parents[2]
    digest = hashlib.sha256()
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            digest.update(str(path.relative_to(root)).encode() + b"\0")
            try:
                digest.update(path.read_bytes())
            except OSError:  # a file removed while hashing (another engineer's edit): skip it
                continue
    return digest.hexdigest()[:16]


def options_hash(config: dict[str, Any]) -> str:
    payload = json.dumps({k: config.get(k) for k in OPTION_KEYS}, sort_keys=True, default=str)
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


class RunLock:
    """Exclusive lock on a run folder for as long as the run goes on (a context manager)."""

    def __init__(self, folder: Path):
        self.path = Path(folder) / ".lock"
        self._fd: int | None = None

    def __enter__(self) -> RunLock:
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 64).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise MbappeError(f"{self.path.parent}: another mbappe run (pid {holder}) is writing to this "
                              f"folder; wait for it or choose another --out") from None
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self._fd = fd
        _wait_for_workers(self.path.parent)
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing drops the flock; the file stays (harmless, reused)
            self._fd = None


def is_locked(folder: Path) -> bool:
    """Whether a ``RunLock`` is held on ``folder`` (an mbappe run is writing there); reads only."""
    lock = Path(folder) / ".lock"
    if not lock.exists():
        return False
    fd = os.open(lock, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    except BlockingIOError:
        return True
    finally:
        os.close(fd)


WORKERS_LOCK = ".workers.lock"


def hold_worker_lock(out_dir) -> None:
    """A worker takes a shared lock on the run folder for its lifetime (released when it exits):
    a driver that starts on the folder waits for workers of a killed driver still finishing a
    scenario, so ``--resume`` never runs a scenario that such a worker is about to write."""
    try:
        fd = os.open(Path(out_dir) / WORKERS_LOCK, os.O_RDWR | os.O_CREAT, 0o644)
        fcntl.flock(fd, fcntl.LOCK_SH)
    except OSError:
        return  # the row is still written; only the wait on resume is lost


def _wait_for_workers(folder: Path) -> None:
    import sys

    fd = os.open(folder / WORKERS_LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            print(f"mbappe: {folder}: waiting for the workers of an interrupted run to finish their scenario",
                  file=sys.stderr)
            fcntl.flock(fd, fcntl.LOCK_EX)
        fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


LOCK_FILES = (".lock", WORKERS_LOCK)


def is_run_folder(folder: Path) -> bool:
    return (Path(folder) / "run.json").is_file() or (Path(folder) / "rows").is_dir()


def check_run_out(folder: Path, resume: bool) -> None:
    """What ``mbappe run --out DIR`` refuses before it writes anything: a study folder, ``--resume``
    (or ``--retry-failed``) where there is no run to resume, and a new run into a folder that holds
    other files (the run would mix its files with them). A run folder is checked later, under the
    lock (``run_batch``: another run's rows, another configuration)."""
    folder = Path(folder)
    if (folder / "study.json").is_file():
        raise MbappeError(f"{folder}: a study folder (study.json), not a run folder: continue it with "
                          f"`mbappe study NAME --resume --out {folder}`, or choose another --out")
    if resume and not is_run_folder(folder):
        what = "does not exist" if not folder.exists() else "is not a run folder (no run.json)"
        raise MbappeError(f"{folder}: {what}: there is no run to resume (drop --resume/--retry-failed "
                          f"to start one)")
    if not resume and folder.is_dir() and not is_run_folder(folder):
        others = sorted(p.name for p in folder.iterdir() if p.name not in LOCK_FILES)
        if others:
            more = f" and {len(others) - 1} more" if len(others) > 1 else ""
            raise MbappeError(f"{folder}: not empty and not a run folder (holds {others[0]}{more}): choose "
                              f"a new or empty --out")


def read_row(path: Path) -> dict[str, Any]:
    """One ``rows/<id>.json``; MbappeError naming the file when it is not a result row."""
    try:
        row = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MbappeError(f"{path}: corrupt result row ({exc}); delete it and run `mbappe run --resume` "
                          f"to run that scenario again") from None
    if not isinstance(row, dict) or "scenario_id" not in row or "status" not in row:
        raise MbappeError(f"{path}: not a result row (no scenario_id/status); delete it and run "
                          f"`mbappe run --resume` to run that scenario again")
    return row


def scan_rows(out_dir: Path) -> tuple[dict[str, dict[str, Any]], dict[str, str]]:
    """(rows by scenario id, {scenario id: problem} of the corrupt ones)."""
    rows, corrupt = {}, {}
    folder = Path(out_dir) / "rows"
    for path in sorted(folder.glob("*.json")) if folder.is_dir() else []:
        try:
            rows[path.stem] = read_row(path)
        except MbappeError as exc:
            corrupt[path.stem] = str(exc)
    return rows, corrupt


def read_run_json(path: Path) -> dict[str, Any]:
    try:
        previous = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MbappeError(f"{path}: corrupt run.json ({exc}); move the folder aside or choose another "
                          f"--out") from None
    if not isinstance(previous, dict) or not isinstance(previous.get("config"), dict):
        raise MbappeError(f"{path}: not an mbappe run.json (no 'config')")
    return previous


def die_with_parent() -> None:
    """Linux: SIGKILL this worker when its parent (the forkserver, which exits with the driver)
    dies, so a killed driver leaves no orphan still writing rows that ``--resume`` would also run.
    A no-op elsewhere."""
    import ctypes
    import signal
    import sys

    if not sys.platform.startswith("linux"):
        return
    parent = os.getppid()
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # the parent died before prctl took effect
        os._exit(1)
