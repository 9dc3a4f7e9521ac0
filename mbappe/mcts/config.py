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
BACKUPS = ("mean", "max")
CENTRELINES = ("route", "all")
SPEED_LIMITS = ("lane", "legal")
STEERING_GRIDS = ("uniform", "curvature")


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

    @classmethod
    def from_options(cls, **options) -> MctsConfig:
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
        +-0.15 m/s^2 and +-pi/240 per 0.1 s step x 10 steps = +-1.5 m/s^2 (3 bins), +-pi/24 (1 bin)."""
        return (3, 1) if self.constraint_bins == "paper" else (2, 2)

    @property
    def root_bins(self) -> tuple[int, int]:
        return (3, 1) if self.constraint_bins == "paper" else (5, 5)
