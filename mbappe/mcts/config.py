"""Every option of the MBAPPE tree (defaults = the paper), validated once.

``MctsConfig.from_options(**kwargs)`` takes what ``mbappe run --planner-opt key=value`` gives.
Each field's one-line help is its ``metadata["help"]`` (``option_help()``); the options table of
docs/mbappe.md is generated from them and the presets (``python -m mbappe.planners.options_doc``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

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
TRACKED_OUTPUTS = ("off", "tracked", "compensated")
HEDGE_CLOSE = ("all", "ttc", "none")
CENTRELINES = ("route", "all")
SPEED_LIMITS = ("lane", "legal")
STEERING_GRIDS = ("uniform", "curvature", "lane")
SPEED_CAPS = ("none", "reference")
ROOT_CENTRES = ("previous", "measured")
PRESETS_NAMES = ("default", "paper", "reference")


def _option(default, help_text: str):
    """A field with its one-line help (``metadata["help"]``): ``python -m mbappe.planners.options_doc``
    prints the options table of docs/mbappe.md from these."""
    return field(default=default, metadata={"help": help_text})


@dataclass(frozen=True)
class MctsConfig:
    """The tree's options; each field's help is in its metadata (``option_help()``)."""

    prior: str = _option("both", "P_h + P_l (paper); `learned` (P_l at t <= T, uniform after), "
                                 "`crafted` (P_h), `none` (uniform) for the ablations")
    constraints: str = _option("both", "tree and node continuity constraints (paper); `tree`, `node`, `none`")
    select: str = _option("q", "extraction: `q` max Q (paper) | `visits` most visits (reference code, "
                               "ties by Q)")
    simulations: int = _option(256, "simulations per tick (>= 1)")
    horizon: float = _option(8.0, "s of tree depth, 1..8: at most horizon / 1 s decision levels "
                                  "(the output trajectory is always 8 s)")
    c_puct: float = _option(2.0, "PUCT's exploration weight (>= 0)")
    prior_sigma2: float = _option(100.0, "the priors' Gaussian variance in grid-index units")
    learned_prior_time: float = _option(1.0, "T, s: P_l for children at t <= T (the root's children)")
    prior_kernel: str = _option("gaussian", "`gaussian` (paper) | `laplace` (reference code: "
                                            "exp(-|i - c| / 100) per axis)")
    crafted_centre: str = _option("paper", "P_h's centre: `paper` a = 0 | `reference` a = +1 m/s^2 "
                                           "below the speed cap")
    greedy_first: bool = _option(False, "reference code: argmax-prior first descent; if it reaches 8 s "
                                        "without failure the search stops there")
    constraint_bins: str = _option("paper", "window half-widths per decision: `paper` +-3 accel / +-1 steer "
                                            "bins | `reference` +-2 bins at nodes, +-4 at the root")
    collision_margins: bool = _option(False, "reference code: vehicles +0.7 m length / +0.3 m width, "
                                             "pedestrians +0.5 m, static objects +0.2 m")
    terminal: str = _option("collision,offroad,offroute",
                            "failures that end a branch (comma list; '' = none)")
    lateral_accel_limit: float = _option(10.0, "m/s^2, steering mask: v^2 tan(delta) / L >= limit is masked")
    raster_resolution: float = _option(0.5, "m per pixel of the drivable / route raster")
    speed_limit: str = _option("legal", "progress normaliser: `legal` RoadMap.speed_limit (on a junction "
                                        "lane the max of the lanes in and out) | `lane` SUMO's own lane "
                                        "speed (the turn speed on junction lanes)")
    centreline: str = _option("route", "`route`: nearest centreline among the route's lanes first | "
                                       "`all`: any car lane")
    route_junctions: bool = _option(True, "the junction areas the route crosses count as route (nuPlan's "
                                          "roadblocks); false: only the route's lanes and joining "
                                          "internal lanes")
    backup: str = _option("mean", "`mean`: Q = mean return (paper, MuZero) | `max`: reward + best visited "
                                  "child | `best`: best value with the look-ahead tail (design item 3)")
    drivable_check: str = _option("centre", "off the drivable area: `centre` the box centre (reference code; "
                                            "the paper is silent) | `corners` any box corner (nuPlan's test)")
    drivable_margin: float = _option(0.0, "m a corner may stick out with drivable_check=corners (the box "
                                          "shrunk by it; negative: grown)")
    steering_grid: str = _option("uniform", "the 13 steering bins: `uniform` angles in [-pi/4, pi/4] (paper) "
                                            "| `curvature` recomputed each tick, atan(L kappa_j), kappa_j "
                                            "uniform in +-min(1 / L, steering_lat_accel / max(v, floor)^2) "
                                            "| `lane` lateral offsets from the route centreline "
                                            "(design item 1)")
    steering_lat_accel: float = _option(4.0, "m/s^2, curvature grid: lateral acceleration of the outer bins")
    steering_speed_floor: float = _option(3.0, "m/s, curvature grid: speed below which the grid stops "
                                               "widening")
    # --- beyond the paper (docs/mbappe.md, "Beyond the paper"); field defaults = the paper ---
    # steering_grid=lane: the 13 steering bins are lateral offsets from the route centreline
    # (LANE_OFFSETS), reached by a path-tracking law inside each decision
    track_omega: float = _option(1.0, "rad/s, natural frequency of the tracking law's lateral response")
    track_zeta: float = _option(0.9, "the tracking law's damping")
    track_lat_accel: float = _option(4.0, "m/s^2, the tracking law's curvature cap at the current speed "
                                          "(up to 8 m/s)")
    track_lat_accel_high: float = _option(0.0, "m/s^2, the cap from 16 m/s up, linear in between "
                                               "(0: track_lat_accel at every speed)")
    track_speed_floor: float = _option(2.0, "m/s, speed used in the tracking law's gains below it")
    road_lat_accel: float = _option(0.0, "m/s^2: the cap where the route runs on a road's own lanes (a curve "
                                         "between junctions), at any speed; junction turns keep the two "
                                         "above (0: the two above everywhere)")
    steer_rate_limit: float = _option(0.0, "rad/s, |d delta / dt| in the tree (0: none)")
    ramp_steps: int = _option(0, "0: actions held 10 steps (paper); k: ramped from the parent's in k steps")
    max_accel: float = _option(3.0, "m/s^2, accelerations above are masked (the grid's top is 3)")
    speed_penalty: float = _option(0.0, "reward per unit of relative excess over the speed limit")
    speed_cap: str = _option("none", "progress normaliser cap: `reference` = min(limit, 13.4, agents + 1)")
    tail_weight: float = _option(1.0, "backup=best: weight of the progress carried to the horizon")
    recover_depth: int = _option(0, "0: an off-route root never ends branches; d: segments judged by where "
                                    "they end, a branch still off at decision d ends")
    root_centre: str = _option("previous", "tree constraint centre: `previous` tick's action | `measured` "
                                           "ego state (reference code)")
    # window half-widths in bins (-1: from constraint_bins)
    node_accel_bins: int = _option(-1, "node window half-width, acceleration bins (-1: from constraint_bins)")
    node_steer_bins: int = _option(-1, "node window half-width, steering bins (-1: from constraint_bins)")
    root_accel_bins: int = _option(-1, "root window half-width, acceleration bins (-1: from constraint_bins)")
    root_steer_bins: int = _option(-1, "root window half-width, steering bins (-1: from constraint_bins)")
    time_budget_ms: float = _option(0.0, "stop searching once this much time is spent, in chunks of 16 "
                                         "simulations (0: run every simulation; not bit-reproducible)")
    red_light_wall: str = _option("lane", "walls behind a stop signal: `lane` its junction lanes | "
                                          "`junction` the whole junction")
    pedestrian_margin: float = _option(0.0, "m added to pedestrians' box length and width in the world model")
    ignore_followers: bool = _option(False, "leave the vehicles following the ego in its lane (or driving "
                                            "through it) out of the world")
    forecast_growth: float = _option(0.0, "m/s^2: moving agents' boxes stretched forward by 0.5 g t^2 "
                                          "(max 8 m)")
    brake_growth: bool = _option(False, "braking vehicles' boxes stretched back to where they would stop "
                                        "(below -brake_decel over their last 0.2 s; at most 10 m)")
    brake_decel: float = _option(1.5, "m/s^2: a vehicle decelerating harder than this counts as braking "
                                      "(brake_growth)")
    tracked_check: int = _option(0, "root choices whose plans are LQR-tracked from the measured state for "
                                    "3 s and checked; the first clean one is executed (0: off; design "
                                    "item 8)")
    hedge_horizon: float = _option(0.0, "s: vehicles angling off their forecast also kept on their "
                                        "constant-velocity future this long (0: off)")
    hedge_stopped: bool = _option(False, "with hedge_horizon: a vehicle below 1 m/s also kept on the "
                                         "velocity of its last 0.5 s of positions that long, when its "
                                         "forecast leaves it (a car shifted sideways at a standstill, a "
                                         "forecast drifting a parked car)")
    hedge_turn: bool = _option(False, "with hedge_horizon: no hedge for a moving vehicle whose turn rate "
                                      "of the last 0.5 s explains its forecast (a car following a bend, "
                                      "whose straight line leaves the bend across the next lane)")
    path_followers: bool = _option(False, "with ignore_followers: a vehicle behind the ego on its route path "
                                          "(within 2 m, within 30 deg) is a follower too, not only one "
                                          "behind it along its heading (a turn; steering_grid=lane only)")
    hedge_close: str = _option("all", "which 'close' tests count the hedge copies: `all` (headway and "
                                     "TTC), `ttc` (TTC only), `none` (collisions only: the gap is kept "
                                     "to the forecast)")
    lateral_growth: float = _option(0.0, "m/s^2: against moving agents the ego's half width grows by "
                                         "0.5 g t^2 (t: forecast time, max 0.8 m), a hedge on lateral moves "
                                         "the forecast does not show (a car cutting in)")
    jerk_limit: float = _option(0.0, "m/s^3, the acceleration moves towards the action's at this rate "
                                     "(0: off)")
    start_jerk_limit: float = _option(0.0, "m/s^3, the jerk limit over a scenario's first "
                                           "START_JERK_S seconds (0: jerk_limit): nuPlan's comfort "
                                           "filters fit those frames with one polynomial, so a ramp "
                                           "begun there reads up to 1.5x steeper than it is; "
                                           "not kept, see compensate_speed)")
    start_jerk_rise: float = _option(0.0, "m/s^3: over the first START_JERK_S seconds the acceleration "
                                          "rises (eases off a brake, speeds up) at most this fast; "
                                          "braking harder keeps jerk_limit (0: off)")
    wrong_way_m: float = _option(0.0, "m: a segment (1 s) that travels more than this against the "
                                      "direction of the road lane under the ego's centre fails as "
                                      "leaving the road does (nuPlan's driving-direction compliance "
                                      "halves the score at 2 m of backward progress in 1 s, zeroes "
                                      "it at 6); 0: off")
    yaw_accel_limit: float = _option(0.0, "rad/s^2, steering rate capped at this yaw acceleration "
                                          "(lane mode)")
    headway_time: float = _option(1.0, "s, the gap kept ahead: min gap + v x this (with headway_penalty)")
    headway_min_gap: float = _option(2.0, "m, the headway gap's constant part")
    headway_penalty: float = _option(0.0, "reward of a segment that enters that gap behind an agent (0: off)")
    headway_closing: float = _option(-1.0, "m/s: an agent in the headway gap counts only when the ego "
                                           "closes on it faster than this (its forecast speed along "
                                           "the ego's heading; a lead crawling ahead as fast or pulling "
                                           "away is no time-to-collision risk); -1: every agent in it")
    headway_same_way: bool = _option(False, "the headway gap counts only agents going the ego's way (within "
                                            "45 degrees), not those a turn's stretched box sweeps")
    ttc_penalty: float = _option(0.0, "reward of a segment on course to meet an agent within 0.9 s (0: off)")
    terminal_forfeit: bool = _option(False, "backup=best: a child that fails (collision, off the road or "
                                            "route) also loses its remaining decisions at the headway / "
                                            "TTC penalty's rate")
    forfeit_decisions: int = _option(0, "terminal_forfeit: at most this many remaining decisions are lost "
                                        "(0: all of them)")
    close_once: bool = _option(False, "a branch pays the headway / TTC penalty on its first close segment "
                                      "only (nuPlan scores TTC once per scenario)")
    ttc_agents: str = _option("forecast", "the TTC test's agents: `forecast` their forecast poses | "
                                          "`straight` projected straight at their speed, as nuPlan's metric")
    tail_turn_speed: bool = _option(False, "the tail meets curves too sharp for the speed (must slow down "
                                           "first)")
    tail_crossing: bool = _option(False, "the tail meets a car crossing the path (30-150 degrees, over "
                                         "1 m/s) as a wait until it has passed, not as a wall to stop short "
                                         "of")
    tail_contact: bool = _option(False, "the tail finds where the ego would first touch an agent, a road "
                                        "end or a red-light wall (to 0.1 s of travel) and dooms the branch "
                                        "only when a 3 m/s^2 stop, reached at the jerk limit, cannot end "
                                        "before it (off: unless it stops 2 m short of the 0.5 s step it "
                                        "was found at)")
    stopped_ego_speed: float = _option(-1.0, "m/s: collisions are not counted while the ego is at or below "
                                             "this speed (nor the headway penalty), as nuPlan does not count "
                                             "them against it (its stopped-ego class); -1: every overlap "
                                             "counts (the paper)")
    rear_collisions_ok: bool = _option(False, "an agent running into the ego from behind (centre behind the "
                                              "ego's, in line) is not counted")
    widen_when_doomed: bool = _option(False, "search again without the tree constraint's root window when "
                                             "every branch it allows collides")
    emergency_decel: float = _option(0.0, "m/s^2: when even the widened search collides, stop at this "
                                          "deceleration (0: the grid's hardest bin, -3 m/s^2, at the tree's "
                                          "comfort ramp)")
    stop_over_failure: bool = _option(False, "when every branch of the tree constraint collides and the "
                                             "widened search's best leaves the road or collides within 2 s, "
                                             "take a stop at emergency_decel holding the lane if, as the "
                                             "LQR tracker drives it, it is clean for 8 s against the world "
                                             "model (an obstacle too close for the grid's comfort ramp)")
    tracked_output: str = _option("off", "the plan handed to the tracker: `off` the tree's own "
                                         "integration of the chosen path | `tracked` that path as "
                                         "nuPlan's LQR tracker would drive it from the measured state "
                                         "(PDM-Closed's output) | `compensated` poses moved so that the "
                                         "LQR, driving them, drives the chosen path (not when the run's "
                                         "controller is `perfect`)")
    compensate_speed: bool = _option(False, "with tracked_output=compensated under the full LQR: the "
                                            "first second of the plan re-timed so that the tracker's "
                                            "speed loop, through the actuator lag, reaches the plan's "
                                            "next acceleration (its one-step command follows the mean "
                                            "acceleration of the next second, so a ramp came out twice "
                                            "as steep, a jerk the comfort metric fails; tried with "
                                            "start_jerk_limit: val14 -1.9, not kept)")
    preset: str = _option("paper", "which preset the other fields started from (for the record): "
                                   "`default`, `paper`, `reference`")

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
        choice("hedge_close", self.hedge_close, HEDGE_CLOSE)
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
        choice("ttc_agents", self.ttc_agents, ("forecast", "straight"))
        choice("tracked_output", self.tracked_output, TRACKED_OUTPUTS)
        choice("preset", self.preset, tuple(PRESETS))
        if self.ramp_steps < 0 or self.ramp_steps > 10 or self.recover_depth < 0:
            raise MbappeError("mbappe planner: ramp_steps must be in 0..10 and recover_depth >= 0")
        if self.road_lat_accel < 0:
            raise MbappeError("mbappe planner: road_lat_accel must be >= 0 (0: off)")
        if self.track_omega <= 0 or self.track_zeta <= 0 or self.track_lat_accel <= 0:
            raise MbappeError("mbappe planner: track_omega, track_zeta and track_lat_accel must be > 0")
        if self.max_accel < -3.0 or self.time_budget_ms < 0 or self.steer_rate_limit < 0:
            raise MbappeError("mbappe planner: max_accel >= -3, time_budget_ms and steer_rate_limit >= 0")
        if self.brake_decel <= 0:
            raise MbappeError(f"mbappe planner: brake_decel={self.brake_decel} must be > 0 m/s^2")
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
        # ... and handed to it compensated, so that it drives the plan (design item 11: the real
        # split under LQR 81.1 -> 88.5, drivable-area failures 8.6 -> 2.3 %)
        "tracked_output": "compensated",
        "jerk_limit": 3.0,
        "yaw_accel_limit": 1.5,
        "headway_penalty": -0.5,
        # the headway box's constant part: at 2 m it already reached the car ahead in a crawling
        # queue, so any motion behind a slow lead paid the close penalty and waiting paid nothing
        # (design item 13: real subset +4.2 [+0.3, +10.4], val14 +0.3, test14 +0.8)
        "headway_min_gap": 1.0,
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
        # ... and slow ones on where they went over the last 0.5 s: SUMO shifts queued cars sideways
        # at speed 0 and the learned forecasts drift parked ones (design item 14: test14 CR 2.5 ->
        # 1.8 %, 93.4 -> 94.3; val14 94.2 -> 94.3)
        "hedge_stopped": True,
        # a tree doomed even when widened stops at 6 m/s^2, not the grid's -3 (val14, on top of the
        # two above: CR 7 -> 6 under LQR, 9 -> 6 with perfect tracking)
        "emergency_decel": 6.0,
        "stopped_ego_speed": 0.05,
        "widen_when_doomed": True,
        "rear_collisions_ok": True,
        # the lane's direction as nuPlan's driving-direction metric reads it: a 1 s segment going
        # more than 2 m against a road lane fails (design item 12: val14 92.6 -> 93.9, test14
        # 91.7 -> 92.7, driving-direction failures 7 -> 3 on each)
        "wrong_way_m": 2.0,
    },
}


def option_help() -> dict[str, str]:
    """Every MctsConfig field's one-line help, in field order."""
    return {f.name: f.metadata.get("help", "") for f in fields(MctsConfig)}
