"""Proposals (tuplan_garage ``proposal/pdm_generator.py``, ``batch_idm_policy.py``): IDM unrolled
along each lateral path, one policy per target-speed fraction, the leader found in the path's
driving corridor every 2 steps.

Index of a proposal: ``lateral_idx * 5 + longitudinal_idx`` (0 = centreline at 0.2 v_limit).
State per proposal: progress of the rear axle along its path and speed. Leader: progress,
speed (the agent's speed projected on the ego heading; 0 for static objects and red lights) and
rear length (0; free road: the path's end, rear length half the ego length).

The driving corridor of a path is the path from the initial progress to ``max target speed x
8 s`` further, buffered by half the ego width (square caps). An agent's box is in the corridor
when its extent across the path reaches within half the ego width and its extent along the path
overlaps the corridor; it is a candidate when its centre projects ahead of the proposal's
progress; the leader is the candidate nearest to the ego box at the previous pose (the gap along
the path from the ego's front to the box's near end, 0 when they overlap). The public code
intersects shapely polygons; on a path's own frame the two agree for boxes on the path."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from mbappe.planners.pdm.observation import MAP_COUNT, Forecast, RedLight
from mbappe.planners.pdm.path import PDMPath
from mbappe.types import VehicleParameters


@dataclass(frozen=True)
class IDMParameters:
    fractions: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0)
    min_gap: float = 1.0  # s0
    headway: float = 1.5  # T
    accel_max: float = 1.5  # a
    decel_max: float = 3.0  # b
    exponent: float = 10.0  # hard-coded in batch_idm_policy.py


def idm_step(progress, speed, lead_progress, lead_speed, lead_rear, target, dt: float, p: IDMParameters):
    """One explicit-Euler IDM step (batch_idm_policy.py L137-215); the speed is not clipped at 0."""
    braking = 2.0 * np.sqrt(p.accel_max * p.decel_max)
    s_star = p.min_gap + speed * p.headway + speed * (speed - lead_speed) / braking
    s_alpha = np.maximum(lead_progress - progress - lead_rear, p.min_gap)
    accel = p.accel_max * (1.0 - (speed / target) ** p.exponent - (s_star / s_alpha) ** 2)
    accel = np.clip(accel, -p.decel_max, p.accel_max)
    return progress + dt * speed, speed + dt * accel


def path_obstacles(path: PDMPath, forecast: Forecast, lights: list[RedLight], start: float,
                   corridor_length: float, half_width: float):
    """Frenet view of the forecast agents and the red lights on one path: per obstacle (agents
    then lights) and map, whether its box is in the path's corridor, the arc length of its centre
    and of its near end, and its speed along the path. Arrays (N + L, M)."""
    lo, hi = start - half_width, start + corridor_length + half_width
    n, m = forecast.x.shape if forecast.count else (0, MAP_COUNT)
    inside = np.zeros((n, m), dtype=bool)
    centre = np.full((n, m), np.nan)
    near = np.full((n, m), np.nan)
    along = np.zeros((n, m))
    if n:
        s, lateral, heading, _ = path.frenet(np.stack([forecast.x.ravel(), forecast.y.ravel()], axis=1),
                                             max_distance=half_width + float(forecast.radius.max()))
        s, lateral, heading = s.reshape(n, m), lateral.reshape(n, m), heading.reshape(n, m)
        found = np.isfinite(s)
        delta = forecast.heading[:, None] - np.where(found, heading, 0.0)
        hl, hw = forecast.half_length[:, None], forecast.half_width[:, None]
        extent_s = np.abs(hl * np.cos(delta)) + np.abs(hw * np.sin(delta))
        extent_l = np.abs(hl * np.sin(delta)) + np.abs(hw * np.cos(delta))
        with np.errstate(invalid="ignore"):
            inside = found & (np.abs(lateral) - extent_l <= half_width) & (s + extent_s >= lo) \
                & (s - extent_s <= hi)
        centre, near = s, s - extent_s
        # the leader's speed projected on the ego heading (the path's where the ego reaches it)
        along = forecast.speed[:, None] * np.cos(delta)
    rows_inside, rows_centre, rows_near = [inside], [centre], [near]
    for light in lights:  # static for the whole horizon, speed 0
        s, lateral, _, _ = path.frenet(light.points, max_distance=half_width + light.half_width)
        with np.errstate(invalid="ignore"):
            hit = np.isfinite(s) & (np.abs(lateral) <= half_width + light.half_width) & (s >= lo) & (s <= hi)
        rows_inside.append(np.full((1, m), bool(np.any(hit))))
        rows_centre.append(np.full((1, m), float(np.nanmean(s)) if np.any(hit) else np.nan))
        rows_near.append(np.full((1, m), float(np.min(s[hit])) if np.any(hit) else np.nan))
    along = np.concatenate([along, np.zeros((len(lights), m))])
    return (np.concatenate(rows_inside), np.concatenate(rows_centre), np.concatenate(rows_near), along)


class ProposalGenerator:
    """Unrolls the 3 x 5 IDM proposals (4 s) and extends the chosen one to 8 s."""

    def __init__(self, paths: list[PDMPath], rear_xy: np.ndarray, speed: float, speed_limit: float,
                 forecast: Forecast, lights: list[RedLight], vehicle: VehicleParameters,
                 params: IDMParameters = IDMParameters(), dt: float = 0.1, steps: int = 80,
                 update_rate: int = 2, leader_at_first_step: bool = True):
        self.paths, self.params, self.dt, self.update_rate = paths, params, dt, int(update_rate)
        self.leader_at_first_step = leader_at_first_step
        n_long = len(params.fractions)
        self.lateral = np.repeat(np.arange(len(paths)), n_long)
        self.target = np.tile(np.asarray(params.fractions) * speed_limit, len(paths))
        count = len(self.lateral)
        self.progress = np.zeros((count, steps + 1))
        self.speed = np.zeros((count, steps + 1))
        self.lead = np.zeros((count, steps + 1, 3))
        self.front = vehicle.rear_axle_to_center + vehicle.length / 2.0  # rear axle -> front bumper
        self.ego_length = vehicle.length
        corridor = float(np.max(self.target)) * steps * dt
        self.path_length = np.array([paths[k].length for k in self.lateral])
        views = []
        for k, path in enumerate(paths):
            start = float(path.project(rear_xy[None])[0])
            rows = self.lateral == k
            self.progress[rows, 0] = start
            self.speed[rows, 0] = speed
            views.append(path_obstacles(path, forecast, lights, start, corridor, vehicle.width / 2.0))
        # (paths, obstacles, maps), the centre arc length NaN where the box is off the corridor
        self.obstacle_s = np.stack([np.where(v[0], v[1], np.nan) for v in views])
        self.obstacle_near = np.stack([v[2] for v in views])
        self.obstacle_speed = np.stack([v[3] for v in views])

    def leader(self, rows: np.ndarray, progress: np.ndarray, map_index: int):
        """Leader progress, speed and rear length (K,) of the proposals ``rows`` at ``progress``."""
        lateral = self.lateral[rows]
        lead = np.empty((len(rows), 3))
        lead[:, 0] = self.path_length[rows]
        lead[:, 1] = 0.0
        lead[:, 2] = self.ego_length / 2.0
        if self.obstacle_s.shape[1] == 0:
            return lead
        s = self.obstacle_s[lateral, :, map_index]  # (K, n)
        with np.errstate(invalid="ignore"):
            ahead = s > progress[:, None]
        if not np.any(ahead):
            return lead
        near = self.obstacle_near[lateral, :, map_index]
        gap = np.where(ahead, np.maximum(near - (progress + self.front)[:, None], 0.0), np.inf)
        best = np.argmin(gap, axis=1)
        k = np.arange(len(rows))
        found = np.isfinite(gap[k, best])
        lead[found, 0] = progress[found] + gap[k, best][found]
        lead[found, 1] = self.obstacle_speed[lateral, :, map_index][k, best][found]
        lead[found, 2] = 0.0
        return lead

    def unroll(self, rows: np.ndarray, first: int, last: int) -> None:
        """Steps ``first`` .. ``last`` (inclusive) for the proposals ``rows``: ``unroll_numpy``'s
        arithmetic compiled (tests/test_pdm_closed.py compares the two), 5 of PDM's 12 ms a tick
        as the numpy loop over 80 steps."""
        p = self.params
        _unroll_compiled(np.asarray(rows, dtype=np.int64), int(first), int(last), self.progress, self.speed,
                         self.lead, self.target, self.lateral, self.path_length, self.obstacle_s,
                         self.obstacle_near, self.obstacle_speed, float(self.front), float(self.ego_length),
                         float(self.dt), self.update_rate, bool(self.leader_at_first_step), float(p.min_gap),
                         float(p.headway), float(p.accel_max), float(p.decel_max), float(p.exponent))

    def unroll_numpy(self, rows: np.ndarray, first: int, last: int) -> None:
        """``unroll`` with numpy over the rows, step by step: the reference the compiled loop
        follows (``leader`` and ``idm_step`` as the public code's batch policy has them)."""
        for k in range(first, last + 1):
            if k % self.update_rate == 0 or (k == 1 and self.leader_at_first_step):
                self.lead[rows, k] = self.leader(rows, self.progress[rows, k - 1], k // 2)
            else:
                self.lead[rows, k] = self.lead[rows, k - 1]
            lead = self.lead[rows, k]
            self.progress[rows, k], self.speed[rows, k] = idm_step(
                self.progress[rows, k - 1], self.speed[rows, k - 1], lead[:, 0], lead[:, 1], lead[:, 2],
                self.target[rows], self.dt, self.params)

    def poses(self, rows: np.ndarray, count: int) -> np.ndarray:
        """(K, count, 3) rear-axle poses on the paths (the pose at t = 0 is the path's, not the ego's)."""
        out = np.empty((len(rows), count, 3))
        for i, row in enumerate(rows):
            out[i] = self.paths[self.lateral[row]].interpolate(self.progress[row, :count])
        return out


@njit(cache=True, error_model="numpy")  # numpy's division semantics (a zero target speed gives inf)
def _unroll_compiled(rows, first, last, progress, speed, lead, target, lateral, path_length, obstacle_s,
                     obstacle_near, obstacle_speed, front, ego_length, dt, update_rate, leader_at_first_step,
                     min_gap, headway, accel_max, decel_max, exponent):
    """``ProposalGenerator.unroll_numpy`` one proposal at a time: the leader (the first nearest
    obstacle ahead in the path's corridor, else the path's end) every ``update_rate`` steps, then
    one IDM step."""
    braking = 2.0 * math.sqrt(accel_max * decel_max)
    obstacles = obstacle_s.shape[1]
    for k in range(first, last + 1):
        update = k % update_rate == 0 or (k == 1 and leader_at_first_step)
        m = k // 2
        for r in rows:
            if update:
                lead_s, lead_v, lead_rear = path_length[r], 0.0, ego_length / 2.0
                now = progress[r, k - 1]
                path = lateral[r]
                best, best_gap = -1, np.inf
                for j in range(obstacles):
                    if obstacle_s[path, j, m] > now:  # False for NaN (off the corridor)
                        gap = max(obstacle_near[path, j, m] - (now + front), 0.0)
                        if gap < best_gap:
                            best, best_gap = j, gap
                if best >= 0:
                    lead_s, lead_v, lead_rear = now + best_gap, obstacle_speed[path, best, m], 0.0
                lead[r, k, 0], lead[r, k, 1], lead[r, k, 2] = lead_s, lead_v, lead_rear
            else:
                for i in range(3):
                    lead[r, k, i] = lead[r, k - 1, i]
            v, x = speed[r, k - 1], progress[r, k - 1]
            s_star = min_gap + v * headway + v * (v - lead[r, k, 1]) / braking
            s_alpha = max(lead[r, k, 0] - x - lead[r, k, 2], min_gap)
            ratio = s_star / s_alpha
            accel = accel_max * (1.0 - (v / target[r]) ** exponent - ratio * ratio)
            accel = min(max(accel, -decel_max), accel_max)
            progress[r, k] = x + dt * v
            speed[r, k] = v + dt * accel


def warm_up() -> None:
    """Load the compiled unroll (numba's disk cache still costs each new process its first call's
    load and link): the batch forkserver calls this once, so every scenario's worker inherits it."""
    steps = 3
    progress, speed, lead = np.zeros((1, steps)), np.full((1, steps), 5.0), np.zeros((1, steps, 3))
    nan = np.full((1, 1, 2), np.nan)
    _unroll_compiled(np.zeros(1, np.int64), 1, steps - 1, progress, speed, lead, np.full(1, 10.0),
                     np.zeros(1, np.int64), np.full(1, 50.0), nan, nan, np.zeros((1, 1, 2)), 3.9, 5.0, 0.1, 2,
                     True, 1.0, 1.5, 1.5, 3.0, 10.0)
