"""Are two runs the same result? Rows equal except the timing columns (wall_s, plan_time_*), and
the ego/agents/lights/expert history tables byte-identical (planner.parquet holds timings). Used
by ``mbappe compare`` and the fault soak.

Either side may also be one run of a saved table (a report's ``scenarios.csv:RUN``, as
``mbappe report`` reads them): then only the rows are compared (a table keeps no histories), so
published rows can be checked against a new run of the same configuration.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from mbappe.errors import InputFileError, MbappeError
from reports.aggregate import load_table_runs, table_spec
from runner.batch.run import gather
from runner.batch.spec import TIMING_COLUMNS

HISTORY_TABLES = ("ego", "agents", "lights", "expert")


def load_rows(source: str | Path) -> tuple[pd.DataFrame, Path | None]:
    """The rows of a run folder, or of one run of a saved table; and the folder (None for a table)."""
    table = table_spec(source)
    if table is not None:
        path, names = table
        runs = load_table_runs(path, names)
        if len(runs) != 1:
            raise MbappeError(f"{path}: holds {len(runs)} runs; name the one to compare as {path}:RUN "
                              f"(runs: {', '.join(str(r.path) for r in runs)})")
        return runs[0].rows, None
    folder = Path(source)
    if not (folder / "rows").is_dir():
        raise InputFileError(folder, "is not a run folder (no rows/) nor a saved table (FILE.csv:RUN)")
    return gather(folder), folder


def _same(va: pd.Series, vb: pd.Series, rtol: float = 0.0, atol: float = 0.0) -> pd.Series:
    """Cell by cell equality that survives a CSV round trip: numbers compared as floats (equal,
    or within ``atol + rtol * max(|a|, |b|)``), the rest as text, missing equal to missing (an empty text
    is missing)."""
    na, nb = pd.to_numeric(va, errors="coerce"), pd.to_numeric(vb, errors="coerce")
    numeric = (na.notna() | va.isna()) & (nb.notna() | vb.isna())
    if numeric.all():
        close = (na - nb).abs() <= atol + rtol * pd.concat([na.abs(), nb.abs()], axis=1).max(axis=1)
        return (na == nb) | close | (na.isna() & nb.isna())
    ta = va.astype(object).where(va.notna(), "").astype(str)
    tb = vb.astype(object).where(vb.notna(), "").astype(str)
    return ta == tb


def compare_runs(a, b, ignore: tuple[str, ...] = (), common_only: bool = False, rtol: float = 0.0,
                 atol: float = 0.0) -> list[str]:
    """The differences between two runs (empty when they agree). ``common_only``: compare the
    scenarios both hold (a subset run again against the whole published run). ``rtol``, ``atol``:
    numbers may differ by ``atol + rtol * max(|a|, |b|)`` (0, 0: exactly equal; the last digits of
    a metric, and the noise of a signal near zero, move with the numpy / scipy / shapely versions,
    not with the code)."""
    ra, folder_a = load_rows(a)
    rb, folder_b = load_rows(b)
    skip = set(TIMING_COLUMNS) | set(ignore)
    problems = []
    ids_a, ids_b = set(ra["scenario_id"]), set(rb["scenario_id"])
    common = sorted(ids_a & ids_b)
    if not common:
        problems.append(f"scenarios: none in common between {a} and {b}")
    elif ids_a != ids_b and not common_only:
        problems.append(f"scenarios: {len(ids_a - ids_b)} only in {a}, {len(ids_b - ids_a)} only in {b}")
    ra = ra.set_index("scenario_id").loc[common]
    rb = rb.set_index("scenario_id").loc[common]
    columns = sorted((set(ra.columns) | set(rb.columns)) - skip)
    for column in columns:
        if column not in ra.columns or column not in rb.columns:
            problems.append(f"column {column}: only in {a if column in ra.columns else b}")
            continue
        va, vb = ra[column], rb[column]
        same = _same(va, vb, rtol, atol)
        for scenario_id in same.index[~same.to_numpy(bool)]:
            left, right = (v.item() if hasattr(v, "item") else v for v in (va[scenario_id], vb[scenario_id]))
            problems.append(f"{scenario_id} {column}: {left!r} != {right!r}")
    if folder_a is not None and folder_b is not None:
        for scenario_id in common:
            for table in HISTORY_TABLES:
                fa = folder_a / "histories" / scenario_id / f"{table}.parquet"
                fb = folder_b / "histories" / scenario_id / f"{table}.parquet"
                if fa.exists() != fb.exists() or (fa.exists() and fa.read_bytes() != fb.read_bytes()):
                    damaged = [f"{f}: {why}" for f in (fa, fb) for why in [_unreadable(f)] if why]
                    problems.append(f"{scenario_id} history {table}.parquet differs"
                                    + (f" ({'; '.join(damaged)})" if damaged else ""))
    return problems


def _unreadable(path: Path) -> str | None:
    """Why a history table cannot be read (missing, damaged), or None."""
    if not path.exists():
        return "missing"
    try:
        import pyarrow.parquet as pq

        pq.read_metadata(path)
    except Exception as exc:  # noqa: BLE001 - any reader failure: a damaged file
        text = str(exc).strip()
        return f"damaged history table ({text.splitlines()[0] if text else type(exc).__name__})"
    return None
