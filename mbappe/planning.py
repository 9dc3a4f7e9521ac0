"""The planner protocol (like nuPlan's AbstractPlanner) and loading planners by name."""

from __future__ import annotations

import importlib
from typing import Any, Protocol, runtime_checkable

from mbappe.errors import MbappeError
from mbappe.types import Observation, PlannerContext, Trajectory


@runtime_checkable
class Planner(Protocol):
    """A planner: ``initialize`` once per scenario, then ``plan`` every 0.1 s tick."""

    name: str

    def initialize(self, context: PlannerContext) -> None: ...

    def plan(self, observation: Observation) -> Trajectory: ...


# Built-in planners: name -> "module:Class". Options come from ``--planner-opt key=value`` and
# are passed to the constructor as keyword arguments (strings are converted by ``parse_options``).
BUILTIN_PLANNERS: dict[str, str] = {
    "log_replay": "mbappe.planners.log_replay:LogReplayPlanner",
    "constant_velocity": "mbappe.planners.constant_velocity:ConstantVelocityPlanner",
    "idm": "mbappe.planners.idm:IDMPlanner",
    "mbappe": "mbappe.planners.mbappe_planner:MbappePlanner",
    "pdm_closed": "mbappe.planners.pdm_closed:PDMClosedPlanner",
    "learned": "mbappe.planners.learned_only:LearnedOnlyPlanner",
}


def _convert(value: str) -> Any:
    low = value.lower()
    if low in ("true", "yes", "on"):
        return True
    if low in ("false", "no", "off"):
        return False
    if low in ("none", "null"):
        return None
    for cast in (int, float):
        try:
            return cast(value)
        except ValueError:
            pass
    return value


def parse_options(pairs: list[str] | None) -> dict[str, Any]:
    """``["simulations=128", "prior=both"]`` -> ``{"simulations": 128, "prior": "both"}``."""
    options: dict[str, Any] = {}
    for pair in pairs or []:
        if "=" not in pair:
            raise MbappeError(f"planner option '{pair}' is not of the form key=value")
        key, value = pair.split("=", 1)
        options[key.strip().replace("-", "_")] = _convert(value.strip())
    return options


def resolve_planner_class(name: str) -> type:
    """A built-in name or a dotted path ``package.module:Class``."""
    target = BUILTIN_PLANNERS.get(name, name)
    if ":" not in target:
        known = ", ".join(sorted(BUILTIN_PLANNERS))
        raise MbappeError(f"unknown planner '{name}' (built-in: {known}; or give package.module:Class)")
    module_name, class_name = target.split(":", 1)
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise MbappeError(f"planner '{name}': cannot import module '{module_name}': {exc}") from exc
    except SyntaxError as exc:  # a plug-in being written: where, not a traceback
        raise MbappeError(f"{exc.filename}:{exc.lineno}: planner '{name}': SyntaxError in module "
                          f"'{module_name}': {exc.msg}") from None
    except Exception as exc:  # noqa: BLE001 - the module raised while importing
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise MbappeError(f"planner '{name}': importing module '{module_name}' raised "
                          f"{type(exc).__name__}" + (f": {first}" if first else "")) from None
    try:
        return getattr(module, class_name)
    except AttributeError as exc:
        raise MbappeError(f"planner '{name}': module '{module_name}' has no '{class_name}'") from exc


def make_planner(name: str, options: dict[str, Any] | None = None) -> Planner:
    cls = resolve_planner_class(name)
    try:
        planner = cls(**(options or {}))
    except MbappeError:
        raise
    except (TypeError, ValueError) as exc:  # the constructor's own checks of its options
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise MbappeError(f"planner '{name}': bad options {options}: {first}") from exc
    if not hasattr(planner, "plan") or not hasattr(planner, "initialize"):
        raise MbappeError(f"planner '{name}' has no initialize()/plan() methods")
    return planner


def planner_record(planner: Planner) -> dict[str, str]:
    """What a planner actually uses beyond its options, from its optional ``record()`` method
    (MBAPPE: the predictor after any fallback and the checkpoint's sha256): run.json and every
    row keep it, and ``--resume`` refuses a run whose record changed."""
    record = getattr(planner, "record", None)
    if record is None:
        return {}
    return {str(k): "" if v is None else str(v) for k, v in dict(record()).items()}


def planner_nondeterminism(planner: Planner) -> str | None:
    """Why the planner's results are not the same for the same seed, from its optional
    ``nondeterminism()`` method (MBAPPE with ``time_budget_ms``: the search stops on the wall
    clock); None when they are. A run prints it as a warning and keeps it in run.json."""
    check = getattr(planner, "nondeterminism", None)
    return None if check is None else (check() or None)


def preflight_planner(planner: Planner) -> None:
    """Load now what the planner's options name (a predictor, a checkpoint), so a bad option
    fails once, in the parent, before any worker starts. Planners opt in with a ``preflight()``
    method that raises MbappeError; any other exception there is a bad option too."""
    check = getattr(planner, "preflight", None)
    if check is None:
        return
    try:
        check()
    except MbappeError:
        raise
    except Exception as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise MbappeError(f"planner '{getattr(planner, 'name', type(planner).__name__)}': "
                          f"{type(exc).__name__}: {first}") from exc
