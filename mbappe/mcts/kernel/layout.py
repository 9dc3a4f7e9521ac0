"""The kernel's shared layout: indices of the parameter vectors, state and reward columns, terminal
causes, and the grouped inputs (named tuples of arrays) that the stages pass instead of long
argument lists.

numba compiles a ``typing.NamedTuple`` of arrays as a struct: a field read costs what reading a
separate argument did, and ``cache=True`` keeps working (the classes live at module level). The
tuples are built once per tick on the Python side (``WorldModel.kernel_agents`` / ``kernel_map``,
``tree.grow_tree``), except ``Raster`` and ``Lanes``, which the kernel makes from ``MapArrays`` and
the parameter vectors (``geometry.map_views``) so that the grid's origin and sizes have one home.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

# Reward parts (columns of ``terms``).
TERM_PROGRESS, TERM_COLLISION, TERM_ROUTE, TERM_DRIVABLE, TERM_CENTRELINE = 0, 1, 2, 3, 4
TERM_NAMES = ("progress", "collision", "route", "drivable", "centreline")
NUM_TERMS = 5

# Terminal causes (``cause``); 0 = the node may be expanded.
CAUSE_NONE, CAUSE_COLLISION, CAUSE_COLLISION_STATIC, CAUSE_OFFROAD, CAUSE_OFFROUTE, CAUSE_HORIZON = range(6)
CAUSE_NAMES = ("", "collision", "collision_static", "offroad", "offroute", "horizon")

# Bits of ``terminal_mask``: which failures end a branch (the paper: "exploration stops").
TERMINAL_COLLISION, TERMINAL_OFFROAD, TERMINAL_OFFROUTE = 1, 2, 4

# Bits of the world raster.
RASTER_DRIVABLE, RASTER_ROUTE = 1, 2

# Indices into the float parameter vector.
(
    F_CPUCT,
    F_WHEELBASE,
    F_REAR_TO_CENTER,
    F_HALF_LENGTH,
    F_HALF_WIDTH,
    F_LAT_ACCEL_LIMIT,
    F_LEARNED_PRIOR_TIME,
    F_DEFAULT_SPEED_LIMIT,
    F_RASTER_X0,
    F_RASTER_Y0,
    F_RASTER_RES,
    F_GRID_X0,
    F_GRID_Y0,
    F_GRID_CELL,
    F_CENTRE_MAX_DIST,
    F_BRAKE_SLACK,
    F_DT,
    F_COLLISION_PENALTY,
    F_STATIC_PENALTY,
    F_OFFROUTE_PENALTY,
    F_OFFROAD_PENALTY,
    F_DRIVABLE_MARGIN,
    F_MAX_ACCEL,  # m/s^2, accelerations above are masked
    F_TRACK_OMEGA,  # rad/s, natural frequency of the lateral tracking law (steering=lane)
    F_TRACK_ZETA,  # damping of the lateral tracking law
    F_TRACK_LAT_ACCEL,  # m/s^2, the tracking law's curvature is capped at this lateral acceleration
    F_TRACK_SPEED_FLOOR,  # m/s, speed used in the tracking gains below it
    F_STEER_RATE,  # rad/s, steering rate limit (0: none)
    F_MAX_STEER,  # rad, |delta| cap of the tracking law
    F_ROOT_ACCEL,  # m/s^2, the ego's acceleration now (start of the ramps)
    F_ROOT_STEER,  # rad, the ego's steering now
    F_ROOT_OFFSET,  # m, the ego's lateral offset from the reference path now
    F_SPEED_PENALTY,  # reward per unit of relative excess over the speed limit
    F_TAIL_WEIGHT,  # backup=best: weight of the progress extrapolated over the rest of the horizon
    F_SPEED_CAP,  # m/s, cap on the progress normaliser (inf: the lane's limit alone)
    F_JERK_LIMIT,  # m/s^3, the acceleration moves towards the action's at this rate (0: no limit)
    F_YAW_ACCEL_LIMIT,  # rad/s^2, caps the steering rate at this yaw acceleration (0: no cap)
    F_HEADWAY_TIME,  # s, the gap kept ahead: the ego box stretched forward by min gap + v x this
    F_HEADWAY_MIN_GAP,  # m, its minimum
    F_HEADWAY_PENALTY,  # reward of a segment that enters the gap (0: not checked)
    F_TTC_PENALTY,  # reward of a segment whose straight projection hits an agent within 0.9 s
    F_TAIL_TURN_SPEED,  # 1: the tail also meets the path's curves too sharp for the speed
    F_STOPPED_EGO_SPEED,  # m/s: an agent meeting the ego at or below this speed is not its fault (<0: off)
    F_REAR_OK,  # 1: an agent running into the ego from behind is not its fault
    F_TRACK_LAT_ACCEL_HIGH,  # m/s^2, the tracking law's lateral-acceleration cap from 16 m/s up
    F_LATERAL_GROWTH,  # m/s^2: the ego's half width against moving agents grows by 0.5 g t^2 (capped)
    F_ROAD_LAT_ACCEL,  # m/s^2, the cap where the path is on a road's own lanes, not a junction (0: off)
    F_TTC_STRAIGHT,  # 1: the TTC test projects the agents straight too (as the metric), 0: their forecasts
    F_CLOSE_ONCE,  # 1: a branch pays the headway / TTC penalty at most once (on its first such segment)
    F_TAIL_CROSSING,  # 1: the tail waits for a crossing car to pass instead of stopping short of it
    F_HEADWAY_SAME_WAY,  # 1: the headway gap counts only cars going the ego's way (within 45 degrees)
    F_TERMINAL_FORFEIT,  # 1: a failed child forfeits its remaining decisions at the close penalty's rate
    F_WRONG_WAY,  # m: a segment travelling more than this against a road lane's direction fails (0: off)
    F_TAIL_CONTACT,  # 1: the tail's doom test at the refined contact (agent or wall), no 2 m margin
    F_FORFEIT_DECISIONS,  # terminal_forfeit: at most this many remaining decisions lost (0: all)
    F_JERK_RISE,  # m/s^3, the acceleration rises at most this fast (0: F_JERK_LIMIT; start_jerk_rise)
    F_HEADWAY_CLOSING,  # m/s: the headway gap counts a lead only when the ego gains on it faster (<0: all)
) = range(57)
NUM_F = 57
# wrong_way_m: the road lane nearest the ego centre counts when its centreline is this close (m;
# about half a lane: the lane the centre is on, as the metric assigns it)
WRONG_WAY_REACH = 2.0
LATERAL_GROWTH_MAX = 0.8  # m: the lateral_growth hedge never exceeds a quarter of a lane
# The tracking law's lateral-acceleration cap rises linearly from F_TRACK_LAT_ACCEL at this speed
# to F_TRACK_LAT_ACCEL_HIGH at that one (a human's budget in a junction turn, more on open roads).
LAT_BUDGET_LOW_SPEED, LAT_BUDGET_HIGH_SPEED = 8.0, 16.0
# Column of the reference path (after x, y, heading, curvature): 1 where it crosses a junction.
REF_JUNCTION = 4
# Indices into the int parameter vector.
(
    I_SIMULATIONS,
    I_MAX_DEPTH,
    I_NODE_CONSTRAINT,
    I_NODE_ACCEL_BINS,
    I_NODE_STEER_BINS,
    I_ROOT_CONSTRAINT,
    I_ROOT_ACCEL_CENTER,
    I_ROOT_STEER_CENTER,
    I_ROOT_ACCEL_BINS,
    I_ROOT_STEER_BINS,
    I_GREEDY_FIRST,
    I_TERMINAL_MASK,
    I_GRID_NX,
    I_GRID_NY,
    I_STEPS,
    I_DRIVABLE_CORNERS,
    I_BACKUP,  # BACKUP_MEAN (paper), BACKUP_MAX, BACKUP_BEST
    I_STEER_MODE,  # STEER_ANGLE: the grid is steering angles; STEER_LANE: lateral offsets (m)
    I_RAMP_STEPS,  # 0: actions held (paper); k: ramp from the parent's value to the child's in k steps
    I_RECOVER_DEPTH,  # 0: old rule; d: an off-route / off-road root must be back by decision d
    I_HEADWAY_AGENTS,  # the headway test counts the first this many agents (-1: all; hedge copies come last)
    I_TTC_AGENTS,  # the same for the time-to-collision test
) = range(22)
NUM_I = 22

BACKUP_MEAN, BACKUP_MAX, BACKUP_BEST = 0, 1, 2
STEER_ANGLE, STEER_LANE = 0, 1

# Columns of the node ``state``: rear axle x, y, heading, speed at the segment's end, the mean
# acceleration achieved over it, then what the next segment continues from: the last applied
# acceleration and steering, the lateral-offset target, and the reference-path index hint.
(ST_X, ST_Y, ST_YAW, ST_V, ST_ACHIEVED, ST_ACCEL, ST_STEER, ST_OFFSET, ST_REF) = range(9)
NUM_STATE = 9
# Columns of the per-step ``controls``: speed, applied acceleration, steering angle, and (lane
# mode) the lateral-offset target of the step (where the next tick's ramp continues from).
NUM_CONTROLS = 4

NUM_ACCEL = 13
NUM_STEER = 13


class Agents(NamedTuple):
    """The agents' forecasts, time-major: a row a future time (0 = now, 0.1 s apart), a column an
    agent. Every check asks "which agent is near this pose at time t", so one time's agents lie
    side by side in memory: the broad-phase loop reads a contiguous row (3x faster than a strided
    column in a micro-benchmark of that loop alone; the whole search 4 % faster on a quiet core,
    docs/benchmarks.md). Build it with ``agents_from_rows`` from the world model's agent-major
    (A, T) arrays."""

    x: np.ndarray  # (T, A) box centre x
    y: np.ndarray  # (T, A) box centre y
    cos: np.ndarray  # (T, A) cosine of the heading
    sin: np.ndarray  # (T, A) sine of the heading
    half_length: np.ndarray  # (T, A) float64, with the margins and forecast growth
    half_width: np.ndarray  # (A,) float64
    radius: np.ndarray  # (T, A) float64, half diagonal (the broad phase)
    static: np.ndarray  # (A,) int8, 1 = static object


def agents_from_rows(x, y, cos, sin, half_length, half_width, radius, static) -> Agents:
    """``Agents`` from agent-major arrays (a row an agent, (A, T)), transposed to time-major
    contiguous float64; ``half_width`` and ``static`` are per agent, (A,)."""

    def time_major(values):
        return np.ascontiguousarray(np.asarray(values, dtype=np.float64).T)

    return Agents(time_major(x), time_major(y), time_major(cos), time_major(sin), time_major(half_length),
                  np.ascontiguousarray(half_width, dtype=np.float64), time_major(radius),
                  np.ascontiguousarray(static, dtype=np.int8))


class MapArrays(NamedTuple):
    """The tick's map arrays: the raster and the centreline grid (origins and sizes: ``fp``/``ip``)."""

    raster: np.ndarray  # (H, W) uint8, RASTER_* bits
    seg: np.ndarray  # (S, 7) centreline segments: x0, y0, dx, dy, length^2, heading, speed limit
    seg_route: np.ndarray  # (S,) uint8, 1 for the route's segments (preferred)
    cell_start: np.ndarray  # (nx * ny + 1,) int64, a cell's first entry in ``cell_items``
    cell_items: np.ndarray  # int64, segment ids per grid cell


class Raster(NamedTuple):
    """The raster with its origin and resolution (lower-left corner of pixel [0, 0], metres)."""

    bits: np.ndarray
    x0: float
    y0: float
    res: float


class Lanes(NamedTuple):
    """The centreline segments and the uniform grid that finds those near a point."""

    seg: np.ndarray
    on_route: np.ndarray
    cell_start: np.ndarray
    cell_items: np.ndarray
    x0: float
    y0: float
    cell: float
    nx: int
    ny: int
    max_dist: float  # m, no segment farther than this counts


class ActionGrid(NamedTuple):
    """The 13 x 13 action grid and the two prior tables over it (before / after the learned time)."""

    accels: np.ndarray  # (13,) m/s^2
    steers: np.ndarray  # (13,) rad (STEER_ANGLE) or lateral offsets in m (STEER_LANE)
    prior_early: np.ndarray  # (169,) float64
    prior_late: np.ndarray  # (169,) float64


class Nodes(NamedTuple):
    """The tree, struct of arrays (see ``tree.Tree`` for each field's meaning). Node 0 is the root;
    the children of a node are contiguous; the edge into a node is stored on the node."""

    parent: np.ndarray
    depth: np.ndarray
    action: np.ndarray
    first_child: np.ndarray
    num_children: np.ndarray
    visits: np.ndarray
    q: np.ndarray
    prior: np.ndarray
    reward: np.ndarray
    terms: np.ndarray
    cause: np.ndarray
    state: np.ndarray
    poses: np.ndarray
    controls: np.ndarray
    done: np.ndarray


STRUCTURES = ("Agents", "MapArrays", "Raster", "Lanes", "ActionGrid", "Nodes")
# What ``mbappe.mcts.search`` re-exports: the constants and the structures.
__all__ = [name for name in tuple(globals()) if name.isupper() or name in STRUCTURES] + ["agents_from_rows"]
