"""The bad-input audit of the ``mbappe`` command line (issue 25): ``python -m runner.faults.audit
--out DIR [--cache-dir SRC] [--only NAME,...]``.

Each case runs ``python -m runner ...`` as a subprocess in a fresh temporary folder, on small
fixtures built once under ``DIR/fixtures`` (a one-scenario cache copied from SRC, a finished
10-tick run, its report's scenarios.csv), and records the command, the exit code, the first line of
stderr, whether a Python traceback appeared, and whether the expected outcome held: the exit code,
the error line naming the file or option, and nothing half-written (paths that must stay absent,
folders whose files must stay the same). Writes ``DIR/audit.json`` and ``DIR/audit.md`` (the table
of docs/runner.md); exit 0 when every case passes, 1 otherwise.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

TRACEBACK = "Traceback (most recent call last)"
RANDOM = hashlib.sha256(b"audit").digest() * 128  # 4 KiB of bytes that are no format at all


LOCKS = (".lock", ".workers.lock")  # a run folder's lock files (the holder's pid): not a result


def snapshot(path: Path) -> dict[str, str]:
    """relative path -> sha256 of every file under ``path`` (or of ``path`` itself), lock files
    aside; {} when absent."""
    path = Path(path)
    if path.is_file():
        return {".": hashlib.sha256(path.read_bytes()).hexdigest()}
    if not path.is_dir():
        return {}
    return {
        str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(path.rglob("*"))
        if p.is_file() and p.name not in LOCKS
    }


@dataclass
class Fixtures:
    """Built once per audit: ``cache`` (one scenario), ``run`` (its finished run folder), ``csv``
    (that run's report scenarios.csv), ``scenario`` (the id), ``net`` (its map)."""

    root: Path
    source_cache: Path
    cache: Path | None = None
    scenario: str = ""
    run: Path | None = None
    csv: Path | None = None

    def need_cache(self) -> Path:
        if self.cache is None:
            self.cache = mini_cache(self.source_cache, self.root / "cache")
            self.scenario = (self.cache / "splits" / "smoke.txt").read_text().split()[0]
        return self.cache

    def need_run(self) -> Path:
        if self.run is None:
            cache = self.need_cache()
            run = self.root / "run"
            if not (run / "results.parquet").exists():
                shutil.rmtree(run, ignore_errors=True)
                result = mbappe(
                    [
                        "run",
                        "--planner",
                        "constant_velocity",
                        "--split",
                        "smoke",
                        "--limit",
                        "1",
                        "--max-ticks",
                        "10",
                        "--cache-dir",
                        str(cache),
                        "--out",
                        str(run),
                        "--no-progress",
                    ],
                    self.root,
                    cache,
                )
                if result.returncode != 0:
                    raise SystemExit(f"audit fixture run failed: {result.stderr[-2000:]}")
            self.run = run
        return self.run

    def need_csv(self) -> Path:
        if self.csv is None:
            run = self.need_run()
            report = self.root / "report"
            if not (report / "scenarios.csv").exists():
                result = mbappe(["report", str(run), "--out", str(report)], self.root, self.need_cache())
                if result.returncode != 0:
                    raise SystemExit(f"audit fixture report failed: {result.stderr[-2000:]}")
            self.csv = report / "scenarios.csv"
        return self.csv

    @property
    def net(self) -> Path:
        import pandas as pd

        cache = self.need_cache()
        catalogue = pd.read_parquet(cache / "catalogue.parquet")
        map_id = catalogue.set_index("scenario_id").loc[self.scenario, "map_id"]
        return cache / "maps" / map_id / "net.net.xml"


def mini_cache(source: Path, dest: Path) -> Path:
    """A cache holding the first scenario of ``source``'s smoke split only (its log and map)."""
    import pandas as pd

    if (dest / "catalogue.parquet").exists():
        return dest
    first = (source / "splits" / "smoke.txt").read_text().split()[0]
    catalogue = pd.read_parquet(source / "catalogue.parquet")
    row = catalogue[catalogue["scenario_id"] == first].iloc[0]
    tmp = dest.with_name(dest.name + ".part")
    shutil.rmtree(tmp, ignore_errors=True)
    (tmp / "splits").mkdir(parents=True)
    shutil.copy2(source / "catalogue.parquet", tmp / "catalogue.parquet")
    (tmp / "splits" / "smoke.txt").write_text(first + "\n")
    shutil.copytree(source / "logs" / row["log_id"], tmp / "logs" / row["log_id"])
    shutil.copytree(source / "maps" / row["map_id"], tmp / "maps" / row["map_id"])
    tmp.rename(dest)
    return dest


def mbappe(argv: list[str], cwd: Path, cache: Path | None, timeout: float = 300.0):
    env = dict(os.environ)
    if cache is not None:  # nothing falls back on the machine's own cache
        env["MBAPPE_CACHE_DIR"] = str(cache)
    env.setdefault("PYTHONPATH", str(Path(__file__).resolve().parents[2]))
    return subprocess.run(
        [sys.executable, "-m", "runner", *argv],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        errors="replace",
    )


@dataclass
class Ctx:
    """What a case's setup gets: its fresh folder and the shared fixtures (copy before damaging)."""

    tmp: Path
    fx: Fixtures

    @property
    def cache(self) -> Path:
        return self.fx.need_cache()

    @property
    def scenario(self) -> str:
        self.fx.need_cache()
        return self.fx.scenario

    @property
    def run(self) -> Path:
        return self.fx.need_run()

    @property
    def csv(self) -> Path:
        return self.fx.need_csv()

    def cache_copy(self) -> Path:
        dest = self.tmp / "cache"
        shutil.copytree(self.cache, dest)
        return dest

    def run_copy(self, name: str = "run") -> Path:
        dest = self.tmp / name
        shutil.copytree(self.run, dest)
        return dest

    def net_of(self, cache: Path) -> Path:
        return cache / self.fx.net.relative_to(self.cache)

    def write(self, name: str, data: bytes | str) -> Path:
        path = self.tmp / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data if isinstance(data, bytes) else data.encode())
        return path

    def readonly_dir(self) -> Path:
        """A folder this process cannot write into (as root, mode bits do not stop it: /proc)."""
        if os.geteuid() == 0:
            return Path("/proc/mbappe-audit-readonly")
        folder = self.tmp / "readonly"
        folder.mkdir()
        folder.chmod(0o555)
        return folder


@dataclass
class Call:
    """A case's command and what must hold after it."""

    argv: list[str]
    names: list[str] = field(default_factory=list)  # in the error line (or stdout, for exit 1)
    absent: list[Path] = field(default_factory=list)  # must not exist afterwards
    unchanged: list[Path] = field(default_factory=list)  # same files, same bytes afterwards


@dataclass
class Case:
    name: str
    command: str  # the subcommand it exercises
    setup: Callable[[Ctx], Call]
    code: int = 2
    needs: str = ""  # cheapest cases need no fixture: "", "cache", "run", "csv"


CASES: list[Case] = []


def case(command: str, code: int = 2, needs: str = "cache"):
    def register(function: Callable[[Ctx], Call]) -> Callable[[Ctx], Call]:
        CASES.append(
            Case(function.__name__.removeprefix("case_").replace("_", "-"), command, function, code, needs)
        )
        return function

    return register


def RUN(
    ctx: Ctx,
    *extra: str,
    cache: Path | None = None,
    out: Path | None = None,
    planner: str = "constant_velocity",
) -> list[str]:
    return [
        "run",
        "--planner",
        planner,
        "--split",
        "smoke",
        "--limit",
        "1",
        "--max-ticks",
        "10",
        "--cache-dir",
        str(cache or ctx.cache),
        "--out",
        str(out or ctx.tmp / "out"),
        "--no-progress",
        *extra,
    ]


def run_call(ctx: Ctx, *extra: str, names=(), cache=None, planner="constant_velocity") -> Call:
    out = ctx.tmp / "out"
    return Call(RUN(ctx, *extra, cache=cache, out=out, planner=planner), list(names), absent=[out])


# -- scenarios ------------------------------------------------------------------------------------


@case("scenarios build", needs="")
def case_build_unknown_split(ctx):
    return Call(
        ["scenarios", "build", "--split", "nosuch", "--cache-dir", str(ctx.tmp / "c")],
        ["'nosuch'"],
        absent=[ctx.tmp / "c"],
    )


@case("scenarios build", needs="")
def case_build_jobs_0(ctx):
    return Call(
        ["scenarios", "build", "--split", "smoke", "--jobs", "0", "--cache-dir", str(ctx.tmp / "c")],
        ["--jobs"],
        absent=[ctx.tmp / "c"],
    )


@case("scenarios build", needs="")
def case_build_cache_is_a_file(ctx):
    blocker = ctx.write("cachefile", "x")
    return Call(
        ["scenarios", "build", "--split", "smoke", "--cache-dir", str(blocker)],
        [str(blocker)],
        unchanged=[blocker],
    )


@case("scenarios list")
def case_list_unknown_split(ctx):
    return Call(["scenarios", "list", "--split", "nosuch", "--cache-dir", str(ctx.cache)], ["'nosuch'"])


@case("scenarios list")
def case_list_unknown_type(ctx):
    return Call(["scenarios", "list", "--type", "nosuch", "--cache-dir", str(ctx.cache)], ["'nosuch'"])


@case("scenarios list")
def case_list_unknown_map(ctx):
    return Call(["scenarios", "list", "--map", "nosuch", "--cache-dir", str(ctx.cache)], ["'nosuch'"])


@case("scenarios list", needs="")
def case_list_no_catalogue(ctx):
    return Call(
        ["scenarios", "list", "--cache-dir", str(ctx.tmp / "empty")],
        ["catalogue.parquet"],
        absent=[ctx.tmp / "empty"],
    )


@case("scenarios list")
def case_list_truncated_catalogue(ctx):
    cache = ctx.cache_copy()
    path = cache / "catalogue.parquet"
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    return Call(["scenarios", "list", "--cache-dir", str(cache)], [str(path)], unchanged=[cache])


@case("scenarios list")
def case_list_empty_catalogue(ctx):
    cache = ctx.cache_copy()
    (cache / "catalogue.parquet").write_bytes(b"")
    return Call(
        ["scenarios", "list", "--split", "smoke", "--cache-dir", str(cache)],
        [str(cache / "catalogue.parquet")],
        unchanged=[cache],
    )


@case("scenarios list")
def case_list_catalogue_is_a_folder(ctx):
    cache = ctx.cache_copy()
    (cache / "catalogue.parquet").unlink()
    (cache / "catalogue.parquet").mkdir()
    return Call(
        ["scenarios", "list", "--cache-dir", str(cache)],
        [str(cache / "catalogue.parquet")],
        unchanged=[cache],
    )


@case("scenarios list")
def case_list_binary_split_file(ctx):
    cache = ctx.cache_copy()
    split = cache / "splits" / "smoke.txt"
    split.write_bytes(RANDOM)
    return Call(
        ["scenarios", "list", "--split", "smoke", "--cache-dir", str(cache)], [str(split)], unchanged=[cache]
    )


@case("scenarios list")
def case_list_split_file_is_a_folder(ctx):
    cache = ctx.cache_copy()
    split = cache / "splits" / "smoke.txt"
    split.unlink()
    split.mkdir()
    return Call(
        ["scenarios", "list", "--split", "smoke", "--cache-dir", str(cache)], [str(split)], unchanged=[cache]
    )


@case("scenarios list")
def case_list_split_with_unknown_id(ctx):
    cache = ctx.cache_copy()
    split = cache / "splits" / "smoke.txt"
    split.write_text("no-such-scenario\n")
    return Call(
        ["scenarios", "list", "--split", "smoke", "--cache-dir", str(cache)], [str(split)], unchanged=[cache]
    )


@case("scenarios show")
def case_show_unknown_scenario(ctx):
    return Call(
        ["scenarios", "show", "no-such-id", "--cache-dir", str(ctx.cache)],
        ["'no-such-id'"],
        unchanged=[ctx.cache],
    )


@case("scenarios show")
def case_show_plot_bad_suffix(ctx):
    return Call(
        ["scenarios", "show", ctx.scenario, "--cache-dir", str(ctx.cache), "--plot", str(ctx.tmp / "x.txt")],
        [str(ctx.tmp / "x.txt")],
        absent=[ctx.tmp / "x.txt"],
    )


@case("scenarios show")
def case_show_plot_truncated_net(ctx):
    cache = ctx.cache_copy()
    net = ctx.net_of(cache)
    net.write_bytes(net.read_bytes()[:3000])
    return Call(
        ["scenarios", "show", ctx.scenario, "--cache-dir", str(cache), "--plot", str(ctx.tmp / "x.png")],
        [str(net)],
        absent=[ctx.tmp / "x.png"],
    )


@case("scenarios show")
def case_show_plot_empty_net(ctx):
    cache = ctx.cache_copy()
    net = ctx.net_of(cache)
    net.write_bytes(b"")
    return Call(
        ["scenarios", "show", ctx.scenario, "--cache-dir", str(cache), "--plot", str(ctx.tmp / "x.png")],
        [str(net)],
        absent=[ctx.tmp / "x.png"],
    )


@case("scenarios show")
def case_show_plot_net_is_a_folder(ctx):
    cache = ctx.cache_copy()
    net = ctx.net_of(cache)
    net.unlink()
    net.mkdir()
    return Call(
        ["scenarios", "show", ctx.scenario, "--cache-dir", str(cache), "--plot", str(ctx.tmp / "x.png")],
        [str(net)],
        absent=[ctx.tmp / "x.png"],
    )


@case("scenarios show")
def case_show_plot_missing_net(ctx):
    cache = ctx.cache_copy()
    net = ctx.net_of(cache)
    net.unlink()
    return Call(
        ["scenarios", "show", ctx.scenario, "--cache-dir", str(cache), "--plot", str(ctx.tmp / "x.png")],
        [str(net)],
        absent=[ctx.tmp / "x.png"],
    )


def _import(ctx, path, *extra) -> Call:
    cache = ctx.tmp / "importcache"
    return Call(
        ["scenarios", "import", str(path), "--cache-dir", str(cache), *extra], [str(path)], absent=[cache]
    )


@case("scenarios import", needs="")
def case_import_missing_file(ctx):
    return _import(ctx, ctx.tmp / "nosuch.net.xml")


@case("scenarios import", needs="")
def case_import_empty_net(ctx):
    return _import(ctx, ctx.write("empty.net.xml", b""))


@case("scenarios import", needs="")
def case_import_binary_net(ctx):
    return _import(ctx, ctx.write("binary.net.xml", RANDOM))


@case("scenarios import")
def case_import_truncated_net(ctx):
    return _import(ctx, ctx.write("cut.net.xml", ctx.fx.net.read_bytes()[:5000]), "--end", "60")


@case("scenarios import", needs="")
def case_import_folder_instead_of_file(ctx):
    folder = ctx.tmp / "a.net.xml"
    folder.mkdir()
    return _import(ctx, folder)


@case("scenarios import", needs="")
def case_import_not_a_network_suffix(ctx):
    return _import(ctx, ctx.write("notes.txt", "hello"))


@case("scenarios import")
def case_import_sumocfg_missing_route_file(ctx):
    net = ctx.tmp / "net.net.xml"
    shutil.copy2(ctx.fx.net, net)
    cfg = ctx.write(
        "a.sumocfg",
        '<configuration><input><net-file value="net.net.xml"/>'
        '<route-files value="missing.rou.xml"/></input>'
        '<time><begin value="0"/><end value="30"/></time></configuration>',
    )
    call = _import(ctx, cfg)
    call.names = [str(ctx.tmp / "missing.rou.xml")]
    return call


@case("scenarios import")
def case_import_sumocfg_missing_net_file(ctx):
    cfg = ctx.write(
        "b.sumocfg", '<configuration><input><net-file value="gone.net.xml"/></input></configuration>'
    )
    call = _import(ctx, cfg)
    call.names = [str(ctx.tmp / "gone.net.xml")]
    return call


@case("scenarios import", needs="")
def case_import_binary_sumocfg(ctx):
    return _import(ctx, ctx.write("c.sumocfg", RANDOM))


@case("scenarios import")
def case_import_end_nan(ctx):
    call = _import(ctx, ctx.fx.net, "--end", "nan")
    call.names = ["--end"]
    return call


@case("scenarios import")
def case_import_end_negative(ctx):
    call = _import(ctx, ctx.fx.net, "--end", "-5")
    call.names = ["--end"]
    return call


@case("scenarios import")
def case_import_name_of_a_built_split(ctx):
    call = _import(ctx, ctx.fx.net, "--name", "smoke")
    call.names = ["--name smoke"]
    return call


@case("scenarios import")
def case_import_seed_abc(ctx):
    call = _import(ctx, ctx.fx.net, "--seed", "abc")
    call.names = ["--seed"]
    return call


# -- run ------------------------------------------------------------------------------------------


@case("run")
def case_run_unknown_planner(ctx):
    return run_call(ctx, names=["nosuch"], planner="nosuch")


@case("run")
def case_run_unknown_split(ctx):
    out = ctx.tmp / "out"
    argv = RUN(ctx, out=out)
    argv[argv.index("smoke")] = "nosuch"
    return Call(argv, ["'nosuch'"], absent=[out])


@case("run")
def case_run_unknown_type(ctx):
    return run_call(ctx, "--types", "nosuch", names=["nosuch"])


@case("run")
def case_run_unknown_scenario(ctx):
    return run_call(ctx, "--scenarios", "no-such-id", names=["no-such-id"])


@case("run")
def case_run_scenarios_file_missing(ctx):
    return run_call(ctx, "--scenarios", f"@{ctx.tmp / 'ids.txt'}", names=[str(ctx.tmp / "ids.txt")])


@case("run")
def case_run_scenarios_file_is_a_folder(ctx):
    (ctx.tmp / "ids").mkdir()
    return run_call(ctx, "--scenarios", f"@{ctx.tmp / 'ids'}", names=[str(ctx.tmp / "ids")])


@case("run")
def case_run_unknown_planner_option(ctx):
    return run_call(ctx, "--planner-opt", "nosuch=1", names=["nosuch"], planner="idm")


@case("run")
def case_run_planner_option_without_value(ctx):
    return run_call(ctx, "--planner-opt", "nosuch", names=["nosuch"], planner="idm")


@case("run")
def case_run_planner_option_bad_value(ctx):
    return run_call(ctx, "--planner-opt", "target_speed=fast", names=["target_speed"], planner="idm")


@case("run")
def case_run_unknown_predictor(ctx):
    return run_call(ctx, "--planner-opt", "predictor=nosuch", names=["nosuch"], planner="mbappe")


@case("run")
def case_run_unknown_backend(ctx):
    return run_call(ctx, "--backend", "nosuch", names=["--backend"])


@case("run")
def case_run_address_without_ray(ctx):
    return run_call(ctx, "--address", "127.0.0.1:1", names=["--address"])


@case("run")
def case_run_workers_0(ctx):
    return run_call(ctx, "--workers", "0", names=["--workers"])


@case("run")
def case_run_limit_0(ctx):
    return run_call(ctx, "--limit", "0", names=["--limit"])


@case("run")
def case_run_limit_negative(ctx):
    return run_call(ctx, "--limit", "-1", names=["--limit"])


@case("run")
def case_run_per_type_negative(ctx):
    return run_call(ctx, "--per-type", "-1", names=["--per-type"])


@case("run")
def case_run_max_ticks_0(ctx):
    return run_call(ctx, "--max-ticks", "0", names=["--max-ticks"])


@case("run")
def case_run_planner_timeout_negative(ctx):
    return run_call(ctx, "--planner-timeout", "-1", names=["--planner-timeout"])


@case("run")
def case_run_planner_timeout_nan(ctx):
    return run_call(ctx, "--planner-timeout", "nan", names=["--planner-timeout"])


@case("run")
def case_run_seed_abc(ctx):
    return run_call(ctx, "--seed", "abc", names=["--seed"])


def _checkpoint_case(ctx, path: Path) -> Call:
    return run_call(ctx, "--planner-opt", f"predictor_checkpoint={path}", names=[str(path)], planner="mbappe")


@case("run")
def case_run_checkpoint_random_bytes(ctx):
    return _checkpoint_case(ctx, ctx.write("random.pt", RANDOM))


@case("run")
def case_run_checkpoint_empty(ctx):
    return _checkpoint_case(ctx, ctx.write("empty.pt", b""))


@case("run")
def case_run_checkpoint_missing(ctx):
    return _checkpoint_case(ctx, ctx.tmp / "missing.pt")


@case("run")
def case_run_checkpoint_is_a_folder(ctx):
    (ctx.tmp / "dir.pt").mkdir()
    return _checkpoint_case(ctx, ctx.tmp / "dir.pt")


@case("run")
def case_run_checkpoint_truncated(ctx):
    from mbappe.predictors.learned import DEFAULT_CHECKPOINT

    data = Path(DEFAULT_CHECKPOINT).read_bytes()
    return _checkpoint_case(ctx, ctx.write("cut.pt", data[: len(data) // 2]))


@case("run")
def case_run_out_is_a_file(ctx):
    blocker = ctx.write("out", "a file")
    return Call(RUN(ctx, out=blocker), [str(blocker)], unchanged=[blocker])


@case("run")
def case_run_out_under_a_file(ctx):
    blocker = ctx.write("blocker", "a file")
    return Call(RUN(ctx, out=blocker / "sub"), [str(blocker / "sub")], unchanged=[blocker])


@case("run")
def case_run_out_readonly(ctx):
    out = ctx.readonly_dir() / "sub"
    return Call(RUN(ctx, out=out), [str(out)], absent=[out])


@case("run")
def case_run_out_not_empty_not_a_run(ctx):
    out = ctx.tmp / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    return Call(RUN(ctx, out=out), [str(out)], unchanged=[out])


@case("run")
def case_run_damaged_log(ctx):
    cache = ctx.cache_copy()
    objects = next((cache / "logs").glob("*/objects.parquet"))
    data = bytearray(objects.read_bytes())
    data[len(data) // 2] ^= 0xFF
    objects.write_bytes(bytes(data))
    return run_call(ctx, cache=cache, names=[str(objects)])


@case("run")
def case_run_empty_meta_json(ctx):
    cache = ctx.cache_copy()
    meta = next((cache / "logs").glob("*/meta.json"))
    meta.write_bytes(b"")
    return run_call(ctx, cache=cache, names=[str(meta)])


@case("run")
def case_run_missing_log_parquet(ctx):
    cache = ctx.cache_copy()
    lights = next((cache / "logs").glob("*/lights.parquet"))
    lights.unlink()
    return run_call(ctx, cache=cache, names=[str(lights)])


@case("run")
def case_run_missing_map(ctx):
    cache = ctx.cache_copy()
    net = ctx.net_of(cache)
    net.unlink()
    return run_call(ctx, cache=cache, names=[str(net)])


@case("run")
def case_run_truncated_net(ctx):
    cache = ctx.cache_copy()
    net = ctx.net_of(cache)
    net.write_bytes(net.read_bytes()[:4000])
    return run_call(ctx, cache=cache, names=[str(net)])


@case("run")
def case_run_corrupt_map_meta(ctx):
    cache = ctx.cache_copy()
    meta = ctx.net_of(cache).parent / "meta.json"
    meta.write_bytes(RANDOM)
    return run_call(ctx, cache=cache, names=[str(meta)])


@case("run", needs="run")
def case_run_resume_other_planner(ctx):
    run = ctx.run_copy()
    return Call(RUN(ctx, "--resume", out=run, planner="idm"), [str(run / "run.json")], unchanged=[run])


@case("run", needs="run")
def case_run_without_resume_on_a_run(ctx):
    run = ctx.run_copy()
    return Call(RUN(ctx, out=run), [str(run)], unchanged=[run])


@case("run")
def case_run_resume_missing_folder(ctx):
    return run_call(ctx, "--resume", names=[str(ctx.tmp / "out")])


@case("run")
def case_run_retry_failed_not_a_run(ctx):
    out = ctx.tmp / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    return Call(RUN(ctx, "--retry-failed", out=out), [str(out)], unchanged=[out])


@case("run", needs="run")
def case_run_resume_corrupt_run_json(ctx):
    run = ctx.run_copy()
    (run / "run.json").write_text('{"config": {"planner"')
    return Call(RUN(ctx, "--resume", out=run), [str(run / "run.json")], unchanged=[run])


@case("run", needs="run")
def case_run_resume_run_json_is_a_list(ctx):
    run = ctx.run_copy()
    (run / "run.json").write_text("[1, 2]")
    return Call(RUN(ctx, "--resume", out=run), [str(run / "run.json")], unchanged=[run])


@case("run", needs="run")
def case_run_resume_run_json_is_a_folder(ctx):
    run = ctx.run_copy()
    (run / "run.json").unlink()
    (run / "run.json").mkdir()
    return Call(RUN(ctx, "--resume", out=run), [str(run / "run.json")], unchanged=[run])


FAULT = "runner.faults.planners:FaultPlanner"


@case("run", code=1)
def case_run_planner_raises(ctx):
    return Call(RUN(ctx, "--planner-opt", "fault=raise", planner=FAULT), ["PlannerFailure", "planner raised"])


@case("run", code=1)
def case_run_planner_returns_nan(ctx):
    return Call(RUN(ctx, "--planner-opt", "fault=nan", planner=FAULT), ["invalid trajectory"])


@case("run", code=1)
def case_run_planner_wrong_shape(ctx):
    return Call(RUN(ctx, "--planner-opt", "fault=shape", planner=FAULT), ["invalid trajectory"])


@case("run")
def case_run_fault_planner_unknown_fault(ctx):
    return run_call(ctx, "--planner-opt", "fault=nope", names=["nope"], planner=FAULT)


@case("run")
def case_run_plugin_module_missing(ctx):
    return run_call(ctx, names=["nosuchpkg"], planner="nosuchpkg.mod:Planner")


# -- report ---------------------------------------------------------------------------------------


@case("report", needs="")
def case_report_no_sources(ctx):
    return Call(["report"], ["RUN_DIR"])


@case("report", needs="")
def case_report_missing_folder(ctx):
    return Call(
        ["report", str(ctx.tmp / "nosuch"), "--out", str(ctx.tmp / "rep")],
        [str(ctx.tmp / "nosuch")],
        absent=[ctx.tmp / "rep"],
    )


@case("report", needs="")
def case_report_not_a_run_folder(ctx):
    folder = ctx.tmp / "folder"
    folder.mkdir()
    (folder / "notes.txt").write_text("x")
    return Call(
        ["report", str(folder), "--out", str(ctx.tmp / "rep")], [str(folder)], absent=[ctx.tmp / "rep"]
    )


def _report_damaged(ctx, damage: Callable[[Path], Path]) -> Call:
    run = ctx.run_copy()
    path = damage(run)
    return Call(["report", str(run), "--out", str(ctx.tmp / "rep")], [str(path)], absent=[ctx.tmp / "rep"])


@case("report", needs="run")
def case_report_truncated_results(ctx):
    def damage(run):
        path = run / "results.parquet"
        path.write_bytes(path.read_bytes()[:200])
        return path

    return _report_damaged(ctx, damage)


@case("report", needs="run")
def case_report_results_is_a_folder(ctx):
    def damage(run):
        path = run / "results.parquet"
        path.unlink()
        path.mkdir()
        return path

    return _report_damaged(ctx, damage)


@case("report", needs="run")
def case_report_binary_row(ctx):
    def damage(run):
        (run / "results.parquet").unlink()
        path = next((run / "rows").glob("*.json"))
        path.write_bytes(RANDOM)
        return path

    return _report_damaged(ctx, damage)


@case("report", needs="run")
def case_report_row_not_an_object(ctx):
    def damage(run):
        (run / "results.parquet").unlink()
        path = next((run / "rows").glob("*.json"))
        path.write_text("[1, 2, 3]")
        return path

    return _report_damaged(ctx, damage)


@case("report", needs="run")
def case_report_empty_row(ctx):
    def damage(run):
        (run / "results.parquet").unlink()
        path = next((run / "rows").glob("*.json"))
        path.write_text("")
        return path

    return _report_damaged(ctx, damage)


@case("report", needs="run")
def case_report_results_without_columns(ctx):
    def damage(run):
        import pandas as pd

        path = run / "results.parquet"
        pd.DataFrame({"a": [1]}).to_parquet(path)
        return path

    return _report_damaged(ctx, damage)


@case("report", needs="csv")
def case_report_csv_unknown_run(ctx):
    return Call(
        ["report", f"{ctx.csv}:NOSUCH", "--out", str(ctx.tmp / "rep")], ["NOSUCH"], absent=[ctx.tmp / "rep"]
    )


@case("report", needs="csv")
def case_report_csv_missing_columns(ctx):
    import pandas as pd

    table = pd.read_csv(ctx.csv).drop(columns=["score", "status"])
    path = ctx.tmp / "scenarios.csv"
    table.to_csv(path, index=False)
    return Call(["report", str(path), "--out", str(ctx.tmp / "rep")], [str(path)], absent=[ctx.tmp / "rep"])


@case("report", needs="")
def case_report_empty_csv(ctx):
    path = ctx.write("scenarios.csv", b"")
    return Call(["report", str(path), "--out", str(ctx.tmp / "rep")], [str(path)], absent=[ctx.tmp / "rep"])


@case("report", needs="")
def case_report_binary_csv(ctx):
    path = ctx.write("scenarios.csv", RANDOM)
    return Call(["report", str(path), "--out", str(ctx.tmp / "rep")], [str(path)], absent=[ctx.tmp / "rep"])


@case("report", needs="")
def case_report_missing_csv(ctx):
    path = ctx.tmp / "gone.csv"
    return Call(["report", f"{path}:a", "--out", str(ctx.tmp / "rep")], [str(path)], absent=[ctx.tmp / "rep"])


@case("report", needs="run")
def case_report_out_is_a_file(ctx):
    blocker = ctx.write("rep", "x")
    return Call(["report", str(ctx.run), "--out", str(blocker)], [str(blocker)], unchanged=[blocker])


@case("report", needs="run")
def case_report_viewer_missing(ctx):
    return Call(
        ["report", str(ctx.run), "--out", str(ctx.tmp / "rep"), "--viewer", str(ctx.tmp / "site")],
        ["--viewer"],
        absent=[ctx.tmp / "rep"],
    )


@case("report", needs="run")
def case_report_same_folder_twice(ctx):
    return Call(
        ["report", str(ctx.run), str(ctx.run), "--out", str(ctx.tmp / "rep")],
        [str(ctx.run)],
        absent=[ctx.tmp / "rep"],
    )


# -- compare --------------------------------------------------------------------------------------


@case("compare", needs="")
def case_compare_two_non_run_folders(ctx):
    a, b = ctx.tmp / "a", ctx.tmp / "b"
    a.mkdir()
    b.mkdir()
    return Call(["compare", str(a), str(b)], [str(a)])


@case("compare", needs="run")
def case_compare_run_and_missing(ctx):
    return Call(["compare", str(ctx.run), str(ctx.tmp / "nosuch")], [str(ctx.tmp / "nosuch")])


@case("compare", code=1, needs="run")
def case_compare_damaged_history(ctx):
    run = ctx.run_copy()
    ego = next((run / "histories").glob("*/ego.parquet"))
    ego.write_bytes(ego.read_bytes()[:100])
    return Call(["compare", str(ctx.run), str(run)], [str(ego)])


@case("compare", needs="run")
def case_compare_binary_row(ctx):
    run = ctx.run_copy()
    row = next((run / "rows").glob("*.json"))
    row.write_bytes(RANDOM)
    return Call(["compare", str(ctx.run), str(run)], [str(row)])


@case("compare", needs="csv")
def case_compare_csv_unknown_run(ctx):
    return Call(["compare", str(ctx.run), f"{ctx.csv}:NOSUCH"], ["NOSUCH"])


@case("compare", needs="")
def case_compare_rtol_negative(ctx):
    a, b = ctx.tmp / "a", ctx.tmp / "b"
    return Call(["compare", str(a), str(b), "--rtol", "-1"], ["--rtol"])


# -- explain --------------------------------------------------------------------------------------


def EXPLAIN(ctx, *extra, scenario=None, out=None, cache=None):
    return [
        "explain",
        "--scenario",
        scenario or ctx.scenario,
        "--tick",
        "0",
        "--out",
        str(out or ctx.tmp / "ex"),
        "--cache-dir",
        str(cache or ctx.cache),
        *extra,
    ]


@case("explain")
def case_explain_unknown_scenario(ctx):
    return Call(EXPLAIN(ctx, scenario="no-such-id"), ["'no-such-id'"], absent=[ctx.tmp / "ex"])


@case("explain")
def case_explain_tick_negative(ctx):
    argv = EXPLAIN(ctx)
    argv[argv.index("--tick") + 1] = "-1"
    return Call(argv, ["--tick"], absent=[ctx.tmp / "ex"])


@case("explain")
def case_explain_unknown_option(ctx):
    return Call(EXPLAIN(ctx, "--planner-opt", "nosuch=1"), ["nosuch"], absent=[ctx.tmp / "ex"])


@case("explain")
def case_explain_bad_checkpoint(ctx):
    bad = ctx.write("random.pt", RANDOM)
    return Call(
        EXPLAIN(ctx, "--planner-opt", f"predictor_checkpoint={bad}"), [str(bad)], absent=[ctx.tmp / "ex"]
    )


@case("explain")
def case_explain_out_is_a_file(ctx):
    blocker = ctx.write("ex", "x")
    return Call(EXPLAIN(ctx, out=blocker), [str(blocker)], unchanged=[blocker])


@case("explain")
def case_explain_damaged_log(ctx):
    cache = ctx.cache_copy()
    objects = next((cache / "logs").glob("*/objects.parquet"))
    objects.write_bytes(objects.read_bytes()[:1000])
    return Call(EXPLAIN(ctx, cache=cache), [str(objects)], absent=[ctx.tmp / "ex"])


# -- view -----------------------------------------------------------------------------------------


@case("view", needs="")
def case_view_missing_folder(ctx):
    return Call(
        ["view", str(ctx.tmp / "nosuch"), "--out", str(ctx.tmp / "site")],
        [str(ctx.tmp / "nosuch")],
        absent=[ctx.tmp / "site"],
    )


@case("view", needs="")
def case_view_not_a_run_folder(ctx):
    folder = ctx.tmp / "folder"
    folder.mkdir()
    return Call(
        ["view", str(folder), "--out", str(ctx.tmp / "site")], [str(folder)], absent=[ctx.tmp / "site"]
    )


@case("view", needs="run")
def case_view_jobs_0(ctx):
    return Call(
        ["view", str(ctx.run), "--out", str(ctx.tmp / "site"), "--jobs", "0"],
        ["--jobs"],
        absent=[ctx.tmp / "site"],
    )


@case("view", needs="run")
def case_view_unknown_scenario(ctx):
    return Call(
        ["view", str(ctx.run), "--out", str(ctx.tmp / "site"), "--scenario", "no-such-id"],
        ["no-such-id"],
        absent=[ctx.tmp / "site"],
    )


@case("view", needs="run")
def case_view_out_is_a_file(ctx):
    blocker = ctx.write("site", "x")
    return Call(["view", str(ctx.run), "--out", str(blocker)], [str(blocker)], unchanged=[blocker])


@case("view", needs="run")
def case_view_corrupt_results(ctx):
    run = ctx.run_copy()
    (run / "results.parquet").write_bytes(RANDOM)
    return Call(
        ["view", str(run), "--out", str(ctx.tmp / "site")],
        [str(run / "results.parquet")],
        absent=[ctx.tmp / "site"],
    )


@case("view", code=1, needs="run")
def case_view_damaged_history(ctx):
    run = ctx.run_copy()
    ego = next((run / "histories").glob("*/ego.parquet"))
    ego.write_bytes(b"")
    return Call(["view", str(run), "--out", str(ctx.tmp / "site"), "--jobs", "1"], [str(ego)])


# -- export ---------------------------------------------------------------------------------------


@case("export", needs="run")
def case_export_unknown_scenario(ctx):
    return Call(
        ["export", "sumo", str(ctx.run), "no-such-id", "--out", str(ctx.tmp / "exp")],
        ["no-such-id"],
        absent=[ctx.tmp / "exp"],
    )


@case("export")
def case_export_not_a_run_folder(ctx):
    folder = ctx.tmp / "folder"
    folder.mkdir()
    return Call(
        ["export", "sumo", str(folder), ctx.scenario, "--out", str(ctx.tmp / "exp")],
        [str(folder)],
        absent=[ctx.tmp / "exp"],
    )


@case("export", needs="run")
def case_export_truncated_history(ctx):
    run = ctx.run_copy()
    ego = next((run / "histories").glob("*/ego.parquet"))
    ego.write_bytes(ego.read_bytes()[:100])
    return Call(
        ["export", "sumo", str(run), ctx.scenario, "--out", str(ctx.tmp / "exp")],
        [str(ego)],
        absent=[ctx.tmp / "exp"],
    )


@case("export", needs="run")
def case_export_history_meta_corrupt(ctx):
    run = ctx.run_copy()
    meta = next((run / "histories").glob("*/meta.json"))
    meta.write_bytes(RANDOM)
    return Call(
        ["export", "sumo", str(run), ctx.scenario, "--out", str(ctx.tmp / "exp")],
        [str(meta)],
        absent=[ctx.tmp / "exp"],
    )


@case("export", needs="run")
def case_export_history_net_missing(ctx):
    run = ctx.run_copy()
    meta = next((run / "histories").glob("*/meta.json"))
    record = json.loads(meta.read_text())
    record["net_file"] = str(ctx.tmp / "gone.net.xml")
    meta.write_text(json.dumps(record))
    return Call(
        ["export", "sumo", str(run), ctx.scenario, "--out", str(ctx.tmp / "exp")],
        [str(ctx.tmp / "gone.net.xml")],
        absent=[ctx.tmp / "exp"],
    )


@case("export", needs="run")
def case_export_out_is_a_file(ctx):
    blocker = ctx.write("exp", "x")
    return Call(
        ["export", "sumo", str(ctx.run), ctx.scenario, "--out", str(blocker)],
        [str(blocker)],
        unchanged=[blocker],
    )


# -- predictor ------------------------------------------------------------------------------------


def TRAIN(ctx, *extra):
    """``predictor train`` on the fixture cache, writing ``c.pt`` in the case's folder."""
    return ["predictor", "train", "--split", "smoke", "--cache-dir", str(ctx.cache), *extra,
            "--out", str(ctx.tmp / "c.pt")]


def EVAL(ctx, *extra):
    return [
        "predictor",
        "eval",
        "--split",
        "smoke",
        "--cache-dir",
        str(ctx.cache),
        "--max-scenarios",
        "1",
        *extra,
    ]


@case("predictor eval")
def case_eval_unknown_predictor(ctx):
    return Call(EVAL(ctx, "--predictors", "nosuch"), ["nosuch"])


@case("predictor eval")
def case_eval_checkpoint_random_bytes(ctx):
    bad = ctx.write("random.pt", RANDOM)
    return Call(EVAL(ctx, "--predictors", "learned", "--checkpoint", str(bad)), [str(bad)])


@case("predictor eval")
def case_eval_checkpoint_missing(ctx):
    return Call(
        EVAL(ctx, "--predictors", "learned", "--checkpoint", str(ctx.tmp / "gone.pt")),
        [str(ctx.tmp / "gone.pt")],
    )


@case("predictor eval")
def case_eval_checkpoint_without_learned(ctx):
    bad = ctx.write("random.pt", RANDOM)
    return Call(EVAL(ctx, "--predictors", "constant_velocity", "--checkpoint", str(bad)), ["--checkpoint"])


@case("predictor eval")
def case_eval_max_scenarios_0(ctx):
    argv = EVAL(ctx)
    argv[argv.index("--max-scenarios") + 1] = "0"
    return Call(argv, ["--max-scenarios"])


@case("predictor eval")
def case_eval_unknown_split(ctx):
    argv = EVAL(ctx)
    argv[argv.index("smoke")] = "nosuch"
    return Call(argv, ["'nosuch'"])


@case("predictor eval")
def case_eval_csv_is_a_folder(ctx):
    (ctx.tmp / "t.csv").mkdir()
    return Call(
        EVAL(ctx, "--predictors", "constant_velocity", "--csv", str(ctx.tmp / "t.csv")),
        [str(ctx.tmp / "t.csv")],
    )


@case("predictor train")
def case_train_epochs_0(ctx):
    return Call(
        TRAIN(ctx, "--epochs", "0"),
        ["--epochs"],
        absent=[ctx.tmp / "c.pt"],
    )


@case("predictor train")
def case_train_lr_nan(ctx):
    return Call(
        TRAIN(ctx, "--lr", "nan"),
        ["--lr"],
        absent=[ctx.tmp / "c.pt"],
    )


@case("predictor train")
def case_train_out_is_a_folder(ctx):
    (ctx.tmp / "c.pt").mkdir()
    return Call(
        TRAIN(ctx),
        [str(ctx.tmp / "c.pt")],
        unchanged=[ctx.tmp / "c.pt"],
    )


# -- study ----------------------------------------------------------------------------------------


def STUDY(ctx, name="prior-ablation", *extra):
    return [
        "study",
        name,
        "--split",
        "smoke",
        "--limit",
        "1",
        "--max-ticks",
        "10",
        "--cache-dir",
        str(ctx.cache),
        "--out",
        str(ctx.tmp / "study"),
        "--no-progress",
        *extra,
    ]


@case("study")
def case_study_unknown_name(ctx):
    return Call(STUDY(ctx, "nosuch"), ["nosuch"], absent=[ctx.tmp / "study"])


@case("study")
def case_study_unknown_config(ctx):
    return Call(STUDY(ctx, "prior-ablation", "--only", "nosuch"), ["nosuch"], absent=[ctx.tmp / "study"])


@case("study")
def case_study_workers_0(ctx):
    return Call(STUDY(ctx, "prior-ablation", "--workers", "0"), ["--workers"], absent=[ctx.tmp / "study"])


@case("study")
def case_study_max_ticks_0(ctx):
    argv = STUDY(ctx)
    argv[argv.index("--max-ticks") + 1] = "0"
    return Call(argv, ["--max-ticks"], absent=[ctx.tmp / "study"])


@case("study")
def case_study_unknown_mbappe_option(ctx):
    return Call(
        STUDY(ctx, "prior-ablation", "--mbappe-opt", "nosuch=1"), ["nosuch"], absent=[ctx.tmp / "study"]
    )


@case("study", needs="run")
def case_study_out_is_a_run_folder(ctx):
    run = ctx.run_copy("study")
    return Call(STUDY(ctx), [str(run)], unchanged=[run])


@case("study")
def case_study_resume_missing(ctx):
    return Call(
        STUDY(ctx, "prior-ablation", "--resume"), [str(ctx.tmp / "study")], absent=[ctx.tmp / "study"]
    )


@case("study")
def case_study_report_only_empty(ctx):
    return Call(
        STUDY(ctx, "prior-ablation", "--report-only"), [str(ctx.tmp / "study")], absent=[ctx.tmp / "study"]
    )


# -- bench ----------------------------------------------------------------------------------------


@case("bench harness")
def case_bench_harness_unknown_scenario(ctx):
    return Call(
        ["bench", "harness", "--split", "smoke", "--cache-dir", str(ctx.cache), "--scenario", "no-such-id"],
        ["no-such-id"],
    )


@case("bench harness")
def case_bench_harness_repeat_0(ctx):
    return Call(
        ["bench", "harness", "--split", "smoke", "--cache-dir", str(ctx.cache), "--repeat", "0"], ["--repeat"]
    )


@case("bench harness")
def case_bench_harness_workers_0(ctx):
    return Call(
        [
            "bench",
            "harness",
            "--split",
            "smoke",
            "--cache-dir",
            str(ctx.cache),
            "--split-run",
            "--workers",
            "0",
            "--out",
            str(ctx.tmp / "b"),
        ],
        ["--workers"],
        absent=[ctx.tmp / "b"],
    )


@case("bench planner")
def case_bench_planner_unknown_planner(ctx):
    return Call(
        [
            "bench",
            "planner",
            "--split",
            "smoke",
            "--cache-dir",
            str(ctx.cache),
            "--planner",
            "nosuch",
            "--ticks",
            "1",
        ],
        ["nosuch"],
    )


@case("bench planner")
def case_bench_planner_ticks_0(ctx):
    return Call(
        ["bench", "planner", "--split", "smoke", "--cache-dir", str(ctx.cache), "--ticks", "0"], ["--ticks"]
    )


@case("bench planner")
def case_bench_planner_simulations_0(ctx):
    return Call(
        [
            "bench",
            "planner",
            "--split",
            "smoke",
            "--cache-dir",
            str(ctx.cache),
            "--ticks",
            "1",
            "--simulations",
            "0",
        ],
        ["--simulations"],
    )


@case("bench planner")
def case_bench_planner_net_missing(ctx):
    return Call(
        ["bench", "planner", "--net", str(ctx.tmp / "gone.net.xml"), "--ticks", "1"],
        [str(ctx.tmp / "gone.net.xml")],
    )


@case("bench metrics", needs="")
def case_bench_metrics_agents_negative(ctx):
    return Call(["bench", "metrics", "--agents", "-1"], ["--agents"])


@case("bench metrics", needs="")
def case_bench_metrics_repeats_0(ctx):
    return Call(["bench", "metrics", "--repeats", "0"], ["--repeats"])


@case("bench predictor", needs="")
def case_bench_predictor_unknown_predictor(ctx):
    return Call(
        ["bench", "predictor", "--predictors", "nosuch", "--repeats", "1", "--agents", "1"], ["nosuch"]
    )


@case("bench predictor", needs="")
def case_bench_predictor_agents_abc(ctx):
    return Call(["bench", "predictor", "--agents", "abc", "--repeats", "1"], ["--agents"])


@case("bench predictor", needs="")
def case_bench_predictor_bad_checkpoint(ctx):
    bad = ctx.write("random.pt", RANDOM)
    return Call(
        [
            "bench",
            "predictor",
            "--predictors",
            "learned",
            "--checkpoint",
            str(bad),
            "--repeats",
            "1",
            "--agents",
            "1",
        ],
        [str(bad)],
    )


@case("bench tracker")
def case_bench_tracker_per_type_negative(ctx):
    return Call(
        [
            "bench",
            "tracker",
            "--split",
            "smoke",
            "--cache-dir",
            str(ctx.cache),
            "--per-type",
            "-1",
            "--no-progress",
        ],
        ["--per-type"],
    )


@case("bench tracker")
def case_bench_tracker_limit_0(ctx):
    return Call(
        [
            "bench",
            "tracker",
            "--split",
            "smoke",
            "--cache-dir",
            str(ctx.cache),
            "--limit",
            "0",
            "--no-progress",
        ],
        ["--limit"],
    )


# -- running the cases ----------------------------------------------------------------------------


def error_line(stderr: str) -> str:
    """The line that answers: ``mbappe: error: ...`` (or argparse's ``mbappe run: error: ...``)."""
    lines = [line for line in stderr.splitlines() if line.strip()]
    for line in lines:
        if line.startswith("mbappe") and ": error: " in line:
            return line
    return lines[0] if lines else ""


def run_case(item: Case, fixtures: Fixtures, work: Path, timeout: float = 300.0) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix=f"{item.name}-", dir=work))
    ctx = Ctx(tmp, fixtures)
    call = item.setup(ctx)
    before = {str(p): snapshot(p) for p in call.unchanged}
    t0 = time.perf_counter()
    try:
        result = mbappe(call.argv, tmp, fixtures.cache, timeout=timeout)
        code, out, err = result.returncode, result.stdout, result.stderr
    except subprocess.TimeoutExpired as exc:
        code, out, err = -9, str(exc.stdout or ""), f"timed out after {timeout:.0f} s"
    wall = time.perf_counter() - t0
    problems = []
    traceback = TRACEBACK in err or TRACEBACK in out
    if traceback:
        problems.append("traceback")
    if code != item.code:
        problems.append(f"exit {code}, expected {item.code}")
    answer = error_line(err)
    if item.code != 2 and code != 2:  # exit 0/1: the output line that names what the case looks for
        lines = [x for x in (out + "\n" + err).splitlines() if x.strip()]
        named = [x for x in lines if call.names and call.names[0] in x]
        answer = (named or [x for x in lines if x.startswith("failed")] or [answer])[0]
    if item.code == 2 and ": error: " not in answer:
        problems.append("no error line")
    text = answer if item.code == 2 else out + "\n" + err
    for name in call.names:
        if name not in text:
            problems.append(f"does not name {name!r}")
    for path in call.absent:
        if Path(path).exists():
            problems.append(f"left {path}")
    for path in call.unchanged:
        if snapshot(path) != before[str(path)]:
            problems.append(f"changed {path}")
    if not problems:
        shutil.rmtree(tmp, ignore_errors=True)
    return {
        "case": item.name,
        "command": item.command,
        "argv": ["mbappe", *call.argv],
        "expected_code": item.code,
        "code": code,
        "first_stderr_line": next((x for x in err.splitlines() if x.strip()), ""),
        "answer": answer,
        "traceback": traceback,
        "ok": not problems,
        "problems": problems,
        "wall_s": round(wall, 2),
        "folder": str(tmp),
    }


def run_audit(
    out: Path,
    source_cache: Path | None,
    only: list[str] | None = None,
    progress: bool = True,
    timeout: float = 300.0,
) -> list[dict]:
    out = Path(out).resolve()
    fixtures = Fixtures(out / "fixtures", Path(source_cache).resolve() if source_cache else _default_cache())
    fixtures.root.mkdir(parents=True, exist_ok=True)
    work = out / "cases"
    work.mkdir(exist_ok=True)
    selected = [c for c in CASES if only is None or c.name in only]
    unknown = sorted(set(only or ()) - {c.name for c in CASES})
    if unknown:
        raise SystemExit(f"unknown case(s): {', '.join(unknown)}")
    results = []
    for i, item in enumerate(selected, 1):
        result = run_case(item, fixtures, work, timeout)
        results.append(result)
        if progress:
            mark = "ok  " if result["ok"] else "FAIL"
            print(
                f"[{i}/{len(selected)}] {mark} {item.name} ({result['code']}, {result['wall_s']} s) "
                f"{'; '.join(result['problems'])}",
                file=sys.stderr,
                flush=True,
            )
    return results


def _default_cache() -> Path:
    from mbappe.paths import default_cache_dir

    return Path(default_cache_dir())


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def shorten(text: str, result: dict, root: Path | None) -> str:
    """Paths as the table prints them: the case's own folder (its working directory) dropped, the
    fixtures as CACHE (the one-scenario cache), RUN (the finished run), TABLE.csv (its report's
    scenarios.csv)."""
    text = text.replace(result["folder"] + "/", "")
    if root is not None:
        fixtures = str(root / "fixtures")
        for path, name in (
            (fixtures + "/report/scenarios.csv", "TABLE.csv"),
            (fixtures + "/cache", "CACHE"),
            (fixtures + "/run", "RUN"),
        ):
            text = text.replace(path, name)
    return text


def totals(results: list[dict]) -> dict:
    return {
        "cases": len(results),
        "pass": sum(r["ok"] for r in results),
        "tracebacks": sum(r["traceback"] for r in results),
        "failed": [r["case"] for r in results if not r["ok"]],
    }


ANSWER_CHARS = 240  # of each answer in the table (audit.json keeps it whole)


def markdown(results: list[dict], root: Path | None = None) -> str:
    """The table of docs/runner.md: case, command, exit code, the one-line answer."""
    lines = ["| case | command | exit | answer |", "|---|---|---|---|"]
    for r in results:
        command = shorten(" ".join(r["argv"]), r, root)
        answer = shorten(r["answer"], r, root)
        if len(answer) > ANSWER_CHARS:  # pyarrow's and torch's messages run on; the start says it
            answer = answer[: ANSWER_CHARS - 4].rstrip() + " ..."
        if not r["ok"]:
            answer = f"FAIL ({'; '.join(r['problems'])}): {answer}"
        lines.append(f"| {r['case']} | `{_cell(command)}` | {r['code']} | {_cell(answer)} |")
    t = totals(results)
    lines += [
        "",
        f"{t['cases']} cases, {t['pass']} pass, {t['tracebacks']} tracebacks, "
        f"{len(t['failed']) - t['tracebacks']} other failures (wrong exit code, message, or output "
        f"half-written).",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m runner.faults.audit", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument(
        "--out", required=True, help="audit folder (fixtures, failing cases' folders, audit.*)"
    )
    parser.add_argument(
        "--cache-dir",
        default=None,
        help="scenario cache to take one smoke scenario from (read only; default the usual)",
    )
    parser.add_argument("--only", default=None, help="comma-separated case names")
    parser.add_argument("--list", action="store_true", help="print the case names and exit")
    parser.add_argument("--timeout", type=float, default=300.0, help="seconds per case (default 300)")
    args = parser.parse_args(argv)
    if args.list:
        for item in CASES:
            print(f"{item.command:<18} {item.name}")
        return 0
    only = [n.strip() for n in args.only.split(",") if n.strip()] if args.only else None
    out = Path(args.out)
    results = run_audit(out, args.cache_dir, only, timeout=args.timeout)
    (out / "audit.json").write_text(json.dumps(results, indent=1))
    (out / "audit.md").write_text(markdown(results, out.resolve()))
    result = totals(results)
    print(json.dumps(result))
    return 1 if result["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())
