"""The project stands on its own: no tracked file points outside the repository (``../shared``,
an absolute path of the development machine), and the real scenarios it needs are shipped in it,
each with its licence."""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import pytest

from sumo_scenarios import data

ROOT = Path(__file__).resolve().parents[1]
CHECKED = ["mbappe", "runner", "sumo_scenarios", "reports", "tests", "scripts", "docs", "README.md"]
# ../shared (the development checkout's neighbour folder, also as a path join: parents[2] /
# "shared") and absolute paths of that machine.
FORBIDDEN = re.compile(r"\.\./shared\b|[\"']shared[\"']\s*/|(?<![\w.~])/(?:work|root)/")
THIS = Path(__file__).resolve().relative_to(ROOT).as_posix()


def tracked_files() -> list[str]:
    try:
        out = subprocess.run(["git", "ls-files", "-z", "--", *CHECKED], cwd=ROOT, check=True,
                             capture_output=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return [f for f in out.decode().split("\0") if f]


def test_no_tracked_file_points_outside_the_repository():
    offending = []
    for name in tracked_files():
        path = ROOT / name
        if name == THIS or name.startswith("sumo_scenarios/data/") or not path.is_file():
            continue  # the shipped scenarios are third-party files, unchanged
        raw = path.read_bytes()
        if b"\0" in raw[:8192]:
            continue  # binary (the checkpoint): no reference a user follows
        for number, line in enumerate(raw.decode("utf-8", errors="replace").splitlines(), 1):
            if FORBIDDEN.search(line):
                offending.append(f"{name}:{number}: {line.strip()[:120]}")
    assert not offending, "paths outside the repository:\n" + "\n".join(offending)


def test_the_pattern_catches_what_it_must():
    for text in ("../shared/data/x", "see `/work/shared/specs/a.md`", "--out /root/runs", '"/work/cache"',
                 'Path(__file__).parents[2] / "shared" / "data"'):
        assert FORBIDDEN.search(text), text
    for text in ("shared/specs/a.md", "runs/work/x", "~/.cache/mbappe", "https://x.org/work/y"):
        assert not FORBIDDEN.search(text), text


@pytest.mark.parametrize("name", sorted(data.SHIPPED))
def test_shipped_scenarios_are_in_the_repository_with_their_licence(name):
    folder = data.SHIPPED[name]
    assert folder.resolve().is_relative_to(ROOT / "sumo_scenarios" / "data")
    assert (folder / "LICENSE").is_file() and "Eclipse Public License" in (folder / "LICENSE").read_text()
    assert list(folder.glob("README*")), f"{folder}: no README"
    assert (folder / "run.sumocfg").is_file() and list(folder.glob("*.net.xml"))
    tracked = set(tracked_files())
    for path in folder.iterdir():
        if path.is_file():
            assert path.relative_to(ROOT).as_posix() in tracked, f"{path} is not committed"


def test_the_code_reads_the_shipped_copies():
    from runner.bench.planner import BOLOGNA_NET
    from sumo_scenarios import build

    if "MBAPPE_BOLOGNA_SUMOCFG" not in os.environ:
        assert build.BOLOGNA_SUMOCFG == data.BOLOGNA_SUMOCFG
    assert BOLOGNA_NET == data.BOLOGNA_NET and data.BOLOGNA_NET.is_file()
    assert data.WILDAU_SUMOCFG.is_file() and data.WILDAU_NET.is_file()
