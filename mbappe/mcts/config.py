"""Every option of the MBAPPE tree (defaults = the paper), validated once.

``MctsConfig.from_options(**kwargs)`` takes what ``mbappe run --planner-opt key=value`` gives.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from mbappe.errors import MbappeError

PRIORS = ("both", "learned", "crafted", "none")
CONSTRAINTS = ("both", "tree", "node", "none")
SELECTS = ("q", "visits")
KERNELS = ("gaussian", "laplace")
CRAFTED_CENTRES = ("paper", "reference")
CONSTRAINT_BINS = ("paper", "reference")
TERMINAL_NAMES = ("collision", "offroad", "offroute")
DRIVABLE_CHECKS = ("corners", "centre")
BACKUPS = ("mean", "max", "best")
CENTRELINES = ("route", "all")
SPEED_LIMITS = ("lane", "legal")
STEERING_GRIDS = ("uniform", "curvature", "lane")
SPEED_CAPS = ("none", "reference")
ROOT_CENTRES = ("previous", "measured")
PRESETS_NAMES = ("default", "paper", "reference")


@dataclass(frozen=True)
class MctsConfig:
    prior: str = "both"  # P_h + P_l (paper); learned | crafted | none (uniform) for the ablations
    constraints: str = "both"  # tree and node continuity constraints; tree | node | none
    select: str = "q"  # extraction: max Q (paper) | most visits (reference code)
    simulations: int = 256
    horizon: float = 8.0  # s, at most horizon / 1 s decision levels
    c_puct: float = 2.0
    prior_sigma2: float = 100.0  # Gaussian variance in grid-index units
    learned_prior_time: float = 1.0  # T: P_l for children at t <= T (the root's children)
    prior_kernel: str = "gaussian"  # reference code: laplace, exp(-|i - c| / 100) per axis
    crafted_centre: str = "paper"  # paper: a = 0; reference: a = +1 m/s^2 below the speed cap
    greedy_first: bool = False  # reference code: argmax-prior first descent, stop if it reaches 8 s
    constraint_bins: str = "paper"  # paper: +-3 accel / +-1 steer bins; reference: +-2 node, +-5 root
    collision_margins: bool = False  # reference code: vehicles +0.7 m / +0.3 m, pedestrians +0.5, static +0.2
    terminal: str = "collision,offroad,offroute"  # failures that end a branch ('' = none)
    lateral_accel_limit: float = 10.0  # m/s^2, steering mask v^2 tan(delta) / L >= limit
    raster_resolution: float = 0.5  # m per pixel of the drivable / route raster
    # progress normaliser: RoadMap.speed_limit (legal: on a junction lane the max of the lanes in
    # and out) | lane: SUMO's own lane speed (the turn speed on junction lanes)
    speed_limit: str = "legal"
    centreline: str = "route"  # nearest centreline among the route's lanes first | all (any car lane)
    route_junctions: bool = True  # the junction areas the route crosses count as route (nuPlan roadblocks)
    backup: str = "mean"  # paper (MuZero): Q = mean return | max: reward + best visited child
    # off the drivable area: the box centre (reference code; the paper is silent) | any box corner
    drivable_check: str = "centre"
    drivable_margin: float = 0.0  # m a corner may stick out with drivable_check=corners
    # the 13 steering angles: uniform in [-pi/4, pi/4] (paper) | curvature: recomputed each tick,
    # atan(L kappa_j), kappa_j uniform in +-min(1 / L, steering_lat_accel / max(v, floor)^2)
    steering_grid: str = "uniform"
    steering_lat_accel: float = 4.0  # m/s^2, curvature grid: lateral acceleration of the outer bins
    steering_speed_floor: float = 3.0  # m/s, curvature grid: speed below which the grid stops widening
    # --- beyond the paper (docs/mbappe.md, "The default and why"); field defaults = the paper ---
    # steering_grid=lane: the 13 steering bins are lateral offsets from the route centreline
    # (LANE_OFFSETS), reached by a path-tracking law inside each decision
    track_omega: float = 1.0  # rad/s, natural frequency of the tracking law's lateral response
    track_zeta: float = 0.9  # its damping
    track_lat_accel: float = 4.0  # m/s^2, its curvature cap at the current speed (up to 8 m/s)
    # m/s^2 from 16 m/s up, linear in between (0: track_lat_accel at every speed)
    track_lat_accel_high: float = 0.0
    track_speed_floor: float = 2.0  # m/s, speed used in its gains below it
    # m/s^2: the cap where the route runs on a road's own lanes (a curve between junctions), at any
    # speed; junction turns keep the two above (0: the two above everywhere)
    road_lat_accel: float = 0.0
    steer_rate_limit: float = 0.0  # rad/s, |d delta / dt| in the tree (0: none)
    ramp_steps: int = 0  # 0: actions held 10 steps (paper); k: ramped from the parent's in k steps
    max_accel: float = 3.0  # m/s^2, accelerations above are masked (the grid's top is 3)
    speed_penalty: float = 0.0  # reward per unit of relative excess over the speed limit
    speed_cap: str = "none"  # progress normaliser cap: reference = min(limit, 13.4, agents + 1)
    tail_weight: float = 1.0  # backup=best: weight of the progress carried to the horizon
    recover_depth: int = 0  # 0: an off-route root never ends branches; d: back by decision d
    root_centre: str = "previous"  # tree constraint centre: previous tick's action | measured ego state
    # window half-widths in bins (-1: from constraint_bins)
    node_accel_bins: int = -1
    node_steer_bins: int = -1
    root_accel_bins: int = -1
    root_steer_bins: int = -1
    time_budget_ms: float = 0.0  # stop searching once this much time is spent (0: run every simulation)
    red_light_wall: str = "lane"  # walls behind a stop signal: its junction lanes | the whole junction
    pedestrian_margin: float = 0.0  # m added to pedestrians' box length and width in the world model
    ignore_followers: bool = False  # leave the vehicles following the ego in its lane out of the world
    forecast_growth: float = 0.0  # m/s^2: moving agents' boxes stretched forward by 0.5 g t^2 (max 8 m)
    brake_growth: bool = False  # braking vehicles' boxes stretched back to where they would stop
    tracked_check: int = 0  # root choices whose plans are LQR-tracked and checked (0: off)
    hedge_horizon: float = 0.0  # s: vehicles also kept on their constant-velocity future this long (0: off)
    # m/s^2: against moving agents the ego's half width grows by 0.5 g t^2 (t: forecast time, max
    # 0.8 m), a hedge on lateral moves the forecast does not show (a car cutting in)
    lateral_growth: float = 0.0
    jerk_limit: float = 0.0  # m/s^3, the acceleration moves towards the action's at this rate (0: off)
    yaw_accel_limit: float = 0.0  # rad/s^2, steering rate capped at this yaw acceleration (lane mode)
    headway_time: float = 1.0  # s, the gap kept ahead: min gap + v x this (with headway_penalty)
    headway_min_gap: float = 2.0  # m
    headway_penalty: float = 0.0  # reward of a segment that enters that gap behind an agent (0: off)
    ttc_penalty: float = 0.0  # reward of a segment on course to meet an agent within 0.9 s (0: off)
    tail_turn_speed: bool = False  # the tail meets curves too sharp for the speed (must slow down first)
    # m/s: collisions are not counted while the ego is at or below this speed, as nuPlan does not
    # count them against it (its stopped-ego class); -1: every overlap counts (the paper)
    stopped_ego_speed: float = -1.0
    # an agent running into the ego from behind (centre behind the ego's, in line) is not counted
    rear_collisions_ok: bool = False
    # search again without the tree constraint's root window when every branch it allows collides
    widen_when_doomed: bool = False
    # m/s^2: when even the widened search collides, stop at this deceleration (0: the grid's
    # hardest bin, -3 m/s^2, at the tree's comfort ramp)
    emergency_decel: float = 0.0
    preset: str = "paper"  # which preset the other fields started from (for the record)

    @classmethod
    def from_options(cls, **options) -> MctsConfig:
        """The preset (``preset=``, default ``default``) with ``options`` over it."""
        preset = str(options.pop("preset", None) or "default")
        if preset not in PRESETS:
            raise MbappeError(f"mbappe planner: preset={preset!r}, expected one of {', '.join(PRESETS)}")
        options = {**PRESETS[preset], **options, "preset": preset}
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(options) - names)
        if unknown:
            raise MbappeError(
                f"mbappe planner: unknown option(s) {', '.join(unknown)} (known: {', '.join(sorted(names))})"
            )
        values = {}
        for f in fields(cls):
            if f.name not in options:
                continue
            value = options[f.name]
            if value is None:
                if f.type != "str":
                    continue
                value = "none"  # parse_options turns the word 'none' into None
            try:
                if f.type == "int":
                    value = int(value)
                elif f.type == "float":
                    value = float(value)
                elif f.type == "bool":
                    value = (
                        value if isinstance(value, bool) else str(value).lower() in ("1", "true", "yes", "on")
                    )
                else:
                    value = str(value)
            except (TypeError, ValueError) as exc:
                raise MbappeError(
                    f"mbappe planner: option {f.name}={options[f.name]!r} is not a {f.type}"
                ) from exc
            values[f.name] = value
        config = cls(**values)
        config.validate()
        return config

    def validate(self) -> None:
        def choice(name, value, allowed):
            if value not in allowed:
                raise MbappeError(f"mbappe planner: {name}={value!r}, expected one of {', '.join(allowed)}")

        choice("prior", self.prior, PRIORS)
        choice("constraints", self.constraints, CONSTRAINTS)
        choice("select", self.select, SELECTS)
        choice("prior_kernel", self.prior_kernel, KERNELS)
        choice("crafted_centre", self.crafted_centre, CRAFTED_CENTRES)
        choice("constraint_bins", self.constraint_bins, CONSTRAINT_BINS)
        choice("drivable_check", self.drivable_check, DRIVABLE_CHECKS)
        choice("backup", self.backup, BACKUPS)
        choice("centreline", self.centreline, CENTRELINES)
        choice("speed_limit", self.speed_limit, SPEED_LIMITS)
        choice("steering_grid", self.steering_grid, STEERING_GRIDS)
        choice("speed_cap", self.speed_cap, SPEED_CAPS)
        choice("root_centre", self.root_centre, ROOT_CENTRES)
        choice("red_light_wall", self.red_light_wall, ("lane", "junction"))
        choice("preset", self.preset, tuple(PRESETS))
        if self.ramp_steps < 0 or self.ramp_steps > 10 or self.recover_depth < 0:
            raise MbappeError("mbappe planner: ramp_steps must be in 0..10 and recover_depth >= 0")
        if self.road_lat_accel < 0:
            raise MbappeError("mbappe planner: road_lat_accel must be >= 0 (0: off)")
        if self.track_omega <= 0 or self.track_zeta <= 0 or self.track_lat_accel <= 0:
            raise MbappeError("mbappe planner: track_omega, track_zeta and track_lat_accel must be > 0")
        if self.max_accel < -3.0 or self.time_budget_ms < 0 or self.steer_rate_limit < 0:
            raise MbappeError("mbappe planner: max_accel >= -3, time_budget_ms and steer_rate_limit >= 0")
        if not 0.0 <= self.emergency_decel <= 10.0:
            raise MbappeError("mbappe planner: emergency_decel must be in 0..10 m/s^2")
        if self.steering_lat_accel <= 0 or self.steering_speed_floor <= 0:
            raise MbappeError("mbappe planner: steering_lat_accel and steering_speed_floor must be > 0")
        for name in self.terminal_names:
            choice("terminal", name, TERMINAL_NAMES)
        if self.simulations < 1:
            raise MbappeError(f"mbappe planner: simulations={self.simulations}, must be >= 1")
        if not 1.0 <= self.horizon <= 8.0:
            raise MbappeError(f"mbappe planner: horizon={self.horizon}, must be in [1, 8] s")
        if self.c_puct < 0 or self.prior_sigma2 <= 0 or self.raster_resolution <= 0:
            raise MbappeError("mbappe planner: c_puct must be >= 0, prior_sigma2 and raster_resolution > 0")

    @property
    def terminal_names(self) -> tuple[str, ...]:
        return tuple(part.strip() for part in self.terminal.replace("+", ",").split(",") if part.strip())

    @property
    def max_depth(self) -> int:
        return int(round(self.horizon))

    @property
    def node_constraint(self) -> bool:
        return self.constraints in ("both", "node")

    @property
    def tree_constraint(self) -> bool:
        return self.constraints in ("both", "tree")

    @property
    def node_bins(self) -> tuple[int, int]:
        """(accel, steer) half-widths of the node window in bins per 1 s decision: the paper's
        +-0.15 m/s^2 and +-pi/240 per 0.1 s step x 10 steps = +-1.5 m/s^2 (3 bins), +-pi/24 (1 bin);
        the reference code's ``< 3``: +-2 bins on both axes."""
        accel, steer = (3, 1) if self.constraint_bins == "paper" else (2, 2)
        return (accel if self.node_accel_bins < 0 else self.node_accel_bins,
                steer if self.node_steer_bins < 0 else self.node_steer_bins)

    @property
    def root_bins(self) -> tuple[int, int]:
        """The tree constraint's half-widths: the node window (paper); the reference code's
        ``< 5`` around the measured state: +-4 bins."""
        accel, steer = (3, 1) if self.constraint_bins == "paper" else (4, 4)
        return (accel if self.root_accel_bins < 0 else self.root_accel_bins,
                steer if self.root_steer_bins < 0 else self.root_steer_bins)


# Presets: option values over the field defaults (which are the paper's literal reading).
PRESETS: dict[str, dict[str, object]] = {
    # the paper as written (docs/mbappe.md, "Paper, reference code and this code")
    "paper": {},
    # the public reference code's choices (specs/mbappe-planner.md, "Reference code, read line by line")
    "reference": {
        "constraint_bins": "reference",
        "root_centre": "measured",
        "prior_kernel": "laplace",
        "crafted_centre": "reference",
        "greedy_first": True,
        "collision_margins": True,
        "select": "visits",
        "speed_cap": "reference",
        "max_accel": 2.0,  # bins +2.5 / +3.0: zero prior and a selection penalty there; masked here
    },
    # the project's default: the best configuration measured on val14 (docs/mbappe.md)
    "default": {
        "steering_grid": "lane",
        "ramp_steps": 5,
        "max_accel": 2.0,
        "speed_penalty": 4.0,
        "backup": "best",
        "select": "q",
        "recover_depth": 3,
        "steer_rate_limit": 0.7,
        "collision_margins": True,
        "node_accel_bins": 2,
        "node_steer_bins": 2,
        "root_accel_bins": 3,
        "root_steer_bins": 2,
        "c_puct": 1.0,
        "red_light_wall": "junction",
        "route_junctions": False,
        "pedestrian_margin": 2.0,
        "ignore_followers": True,
        "forecast_growth": 1.0,
        # a braking lead is not assumed to stop braking (val14 under LQR: CR 5.4 -> 4.3 %)
        "brake_growth": True,
        # the plan checked as nuPlan's LQR tracker drives it (docs/mbappe.md design item 8)
        "tracked_check": 4,
        "jerk_limit": 3.0,
        "yaw_accel_limit": 1.5,
        "headway_penalty": -0.5,
        "ttc_penalty": -1.0,
        "drivable_check": "corners",
        "drivable_margin": 0.0,  # the 0.5 m raster already tolerates up to ~0.35 m
        "tail_turn_speed": True,
        # junction turns at a human's lateral acceleration: at 4 m/s^2 the LQR tracker's lag put
        # the turn exits 0.3-1.2 m off the road (val14 turn types 32-43 under LQR); open-road
        # curves at speed keep 4 (1.5 there made the ego go wide on the curvy maps)
        "track_lat_accel": 1.5,
        "track_lat_accel_high": 4.0,
        # ... but that blend is a proxy for junction vs open road: on a road's own lanes (a 25 m
        # curve between junctions on the curvy maps, taken at 10 m/s, 3.6 m/s^2, by SUMO's drivers)
        # 1.5-2 m/s^2 left the tree unable to hold the curve at the speed it reached under LQR
        # (docs/mbappe.md design item 9: val14 under LQR, DA 7 -> 5 with the two below)
        "road_lat_accel": 4.0,
        # vehicles angling out of their forecast also kept on their constant-velocity future (cut-ins)
        "hedge_horizon": 2.0,
        # a tree doomed even when widened stops at 6 m/s^2, not the grid's -3 (val14, on top of the
        # two above: CR 7 -> 6 under LQR, 9 -> 6 with perfect tracking)
        "emergency_decel": 6.0,
        "stopped_ego_speed": 0.05,
        "widen_when_doomed": True,
        "rear_collisions_ok": True,
    },
}
