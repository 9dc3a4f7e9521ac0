"""A planner that misbehaves on purpose, to exercise the harness's fault handling:
``mbappe run --planner runner.faults.planners:FaultPlanner --planner-opt fault=raise ...``.

It drives at constant velocity until ``at_tick``, then shows its fault:
- ``raise``: raises RuntimeError; ``nan``: returns NaN poses; ``shape``: arrays of different lengths;
- ``slow``: sleeps ``sleep_s`` in every call (for ``--planner-timeout``);
- ``kill``: SIGKILLs its own process (a worker dying mid-scenario: the OOM killer);
- ``segv``: SIGSEGV to its own process (as when SUMO segfaults inside libsumo);
- ``sumo``: closes the libsumo session under the loop (SUMO gone: the next SUMO call fails);
- ``none``: behaves.
``when_file``: the fault fires only while that file exists (a transient fault: delete the file,
then ``mbappe run --retry-failed`` reruns the failed scenarios with the same options).
``fault`` may also map scenario ids to faults, ``"id1=raise;id2=kill"`` (others: none), so one
batch can show every fault beside healthy scenarios."""

from __future__ import annotations

import os
import signal
import time

import numpy as np

from mbappe.planners.constant_velocity import ConstantVelocityPlanner
from mbappe.types import Observation, PlannerContext, Trajectory

FAULTS = ("none", "raise", "nan", "shape", "slow", "kill", "segv", "sumo")


class FaultPlanner(ConstantVelocityPlanner):
    name = "fault"

    def __init__(self, fault: str = "raise", at_tick: int = 3, sleep_s: float = 2.0,
                 when_file: str | None = None):
        super().__init__()
        self.spec, self.at_tick, self.sleep_s = str(fault), int(at_tick), float(sleep_s)
        self.when_file = when_file
        self.fault = "none"
        for value in self._mapping().values() if "=" in self.spec else [self.spec]:
            if value not in FAULTS:
                raise ValueError(f"unknown fault '{value}' (choose from {', '.join(FAULTS)})")

    def _mapping(self) -> dict[str, str]:
        pairs = [p.split("=", 1) for p in self.spec.split(";") if p.strip()]
        return {k.strip(): v.strip() for k, v in pairs}

    def initialize(self, context: PlannerContext) -> None:
        self.fault = self._mapping().get(context.scenario_id, "none") if "=" in self.spec else self.spec
        if self.when_file is not None and not os.path.exists(self.when_file):
            self.fault = "none"

    def plan(self, observation: Observation) -> Trajectory:
        trajectory = super().plan(observation)
        if observation.tick < self.at_tick or self.fault == "none":
            return trajectory
        if self.fault == "raise":
            raise RuntimeError(f"planner failure injected at tick {observation.tick}")
        if self.fault == "nan":
            x = trajectory.x.copy()
            x[len(x) // 2] = np.nan
            return Trajectory(trajectory.time, x, trajectory.y, trajectory.heading, trajectory.speed)
        if self.fault == "shape":
            return Trajectory(trajectory.time, trajectory.x[:-3], trajectory.y, trajectory.heading,
                              trajectory.speed)
        if self.fault == "slow":
            time.sleep(self.sleep_s)
            return trajectory
        if self.fault == "sumo":
            import libsumo

            libsumo.close()
            return trajectory
        os.kill(os.getpid(), signal.SIGSEGV if self.fault == "segv" else signal.SIGKILL)
        return trajectory
