"""The geometry checks every evaluated pose goes through: raster look-ups (drivable area, route),
the ego box against the agents (collisions), the nearest centreline, and where a point lies along
the reference path. They are the inner loops of an expansion (~21 children x 10 poses each), so
they take the grouped arrays (``layout.Agents``, ``Raster``, ``Lanes``) and allocate nothing.

The per-pose checks (``raster_bits``, ``off_drivable``, ``centreline``, ``collides`` / ``collision``
and their ``boxes_separated``) are inlined into their callers (``inline="always"``): a compiled call
takes each array of a structure apart and counts a reference to it on the way in and out, which
for a check that is a few multiplications cost more than the check (with the node arrays reused
as well, ``tree._allocate``, the search ran 0.64x of the time, the same trees; docs/benchmarks.md).
The price is compile time, paid once per install into numba's cache (175 s cold against 91 s,
on a busy 2-core machine).
"""

from __future__ import annotations

import math

from numba import njit

from mbappe.mcts.kernel.layout import (
    F_CENTRE_MAX_DIST,
    F_GRID_CELL,
    F_GRID_X0,
    F_GRID_Y0,
    F_RASTER_RES,
    F_RASTER_X0,
    F_RASTER_Y0,
    I_GRID_NX,
    I_GRID_NY,
    WRONG_WAY_REACH,
    Lanes,
    Raster,
)


@njit(cache=True)
def map_views(fp, ip, world):
    """The raster and the centreline grid of ``world`` (a ``MapArrays``) with their origins and
    sizes from the parameter vectors."""
    raster = Raster(world.raster, fp[F_RASTER_X0], fp[F_RASTER_Y0], fp[F_RASTER_RES])
    lanes = Lanes(
        world.seg,
        world.seg_route,
        world.cell_start,
        world.cell_items,
        fp[F_GRID_X0],
        fp[F_GRID_Y0],
        fp[F_GRID_CELL],
        ip[I_GRID_NX],
        ip[I_GRID_NY],
        fp[F_CENTRE_MAX_DIST],
    )
    return raster, lanes


@njit(cache=True)
def wrap(angle):
    return math.pi - ((math.pi - angle) % (2.0 * math.pi))


@njit(cache=True, inline="always")
def raster_bits(raster, x, y):
    """The raster's bits at (x, y); 0 outside it."""
    ix = int(math.floor((x - raster.x0) / raster.res))
    iy = int(math.floor((y - raster.y0) / raster.res))
    bits = raster.bits
    if ix < 0 or iy < 0 or iy >= bits.shape[0] or ix >= bits.shape[1]:
        return 0
    return bits[iy, ix]


@njit(cache=True, inline="always")
def off_drivable(raster, cx, cy, yaw, hl, hw, corners):
    """Whether the box (centre, heading, half sizes) leaves the drivable bit: its centre only, or
    any of its 4 corners (``corners``; the caller shrinks the box by the allowed margin)."""
    if not corners:
        return (raster_bits(raster, cx, cy) & 1) == 0
    c = math.cos(yaw)
    s = math.sin(yaw)
    for corner in range(4):
        lon = hl if corner < 2 else -hl
        lat = hw if corner % 2 == 0 else -hw
        if (raster_bits(raster, cx + lon * c - lat * s, cy + lon * s + lat * c) & 1) == 0:
            return True
    return False


@njit(cache=True, inline="always")
def centreline(lanes, x, y, heading):
    """Distance to the nearest centreline segment whose direction is within 90 deg of ``heading``,
    |sin| of the heading difference and that lane's speed limit (-1 when none within reach).
    Segments of the route (``lanes.on_route`` 1) win when one is within reach, so that inside a
    junction the ego is measured against the route's connector, not the straightest one. Fourth:
    ``against``, -cos of the heading difference to the nearest road (not junction) lane when that
    lane runs the other way and its centreline is within WRONG_WAY_REACH (the share of the ego's
    speed that nuPlan's driving-direction metric counts as backward progress), else 0.
    ``lanes.seg`` columns: x0, y0, dx, dy, length^2, heading, speed limit, 1 on a junction lane."""
    seg, on_route, cell_start, cell_items = lanes.seg, lanes.on_route, lanes.cell_start, lanes.cell_items
    max_dist = lanes.max_dist
    ix = int(math.floor((x - lanes.x0) / lanes.cell))
    iy = int(math.floor((y - lanes.y0) / lanes.cell))
    best_d2 = max_dist * max_dist
    best_sin = 0.0
    best_speed = -1.0
    route_d2 = max_dist * max_dist
    route_sin = 0.0
    route_speed = -1.0
    road_d2 = WRONG_WAY_REACH * WRONG_WAY_REACH
    road_cos = 1.0
    if ix < 0 or iy < 0 or ix >= lanes.nx or iy >= lanes.ny:
        return max_dist, best_sin, best_speed, 0.0
    c = iy * lanes.nx + ix
    for j in range(cell_start[c], cell_start[c + 1]):
        s = cell_items[j]
        px = x - seg[s, 0]
        py = y - seg[s, 1]
        t = (px * seg[s, 2] + py * seg[s, 3]) / seg[s, 4]
        if t < 0.0:
            t = 0.0
        elif t > 1.0:
            t = 1.0
        ex = px - t * seg[s, 2]
        ey = py - t * seg[s, 3]
        d2 = ex * ex + ey * ey
        route = on_route[s] != 0
        if d2 < road_d2 and seg[s, 7] == 0.0:
            road_d2 = d2
            road_cos = math.cos(heading - seg[s, 5])
        if d2 >= best_d2 and not (route and d2 < route_d2):
            continue  # farther than both bests: its heading cannot matter (the modulo is the cost)
        diff = wrap(heading - seg[s, 5])
        if abs(diff) > 0.5 * math.pi:
            continue
        if d2 < best_d2:
            best_d2 = d2
            best_sin = abs(math.sin(diff))
            best_speed = seg[s, 6]
        if route and d2 < route_d2:
            route_d2 = d2
            route_sin = abs(math.sin(diff))
            route_speed = seg[s, 6]
    against = -road_cos if road_cos < 0.0 else 0.0
    if route_speed > 0.0:
        return math.sqrt(route_d2), route_sin, route_speed, against
    return math.sqrt(best_d2), best_sin, best_speed, against


@njit(cache=True, inline="always")
def boxes_separated(dx, dy, ec, es, hl, hw, ac, asn, ahl, ahw):
    """Separating-axis test of two boxes: the ego (half sizes hl, hw, heading cosine/sine ec, es)
    and an agent whose centre is (dx, dy) from the ego's (half sizes ahl, ahw, heading ac, asn).
    Axes: the ego's (ec, es), (-es, ec) and the agent's (ac, asn), (-asn, ac)."""
    for k in range(4):
        if k == 0:
            ux, uy = ec, es
        elif k == 1:
            ux, uy = -es, ec
        elif k == 2:
            ux, uy = ac, asn
        else:
            ux, uy = -asn, ac
        dist = abs(dx * ux + dy * uy)
        ego_extent = hl * abs(ec * ux + es * uy) + hw * abs(-es * ux + ec * uy)
        ag_extent = ahl * abs(ac * ux + asn * uy) + ahw * abs(-asn * ux + ac * uy)
        if dist > ego_extent + ag_extent:
            return True
    return False


CROSSING_COS = 0.866  # |cos| of the heading difference under which an agent crosses (30 degrees)
SAME_WAY_COS = 0.707  # cos of the heading difference under which an agent goes the ego's way (45 degrees)


@njit(cache=True, inline="always")
def collides(cx, cy, ch, ti, hl, hw, ego_radius, agents, rear_ok=False, grow=0.0, upto=-1):
    """Ego box (centre cx, cy, heading ch) against every agent at future time index ``ti``:
    circle broad phase, then the separating-axis test on the 4 box axes.
    Returns 0 none, CAUSE_COLLISION (vehicle / VRU) or CAUSE_COLLISION_STATIC; a moving agent wins.
    ``rear_ok``: a moving agent whose centre is behind the ego's, in line with it, does not count
    (it runs into the ego from behind: not the ego's fault in nuPlan, and in a non-reactive log
    replay the agents that followed the expert drive through an ego that is ahead of it).
    ``grow``: metres added to the ego's half width against moving agents only. ``upto``: only the
    first ``upto`` agents (-1: all; the world model's hedge copies come after its forecasts)."""
    return collision(cx, cy, ch, ti, hl, hw, ego_radius, agents, rear_ok, grow, -2.0, upto)[0]


@njit(cache=True, inline="always")
def collision(cx, cy, ch, ti, hl, hw, ego_radius, agents, rear_ok=False, grow=0.0, min_cos=-2.0, upto=-1):
    """``collides`` and the agent it found: (result, agent index; -1 with none). ``min_cos``: moving
    agents headed more than acos(min_cos) off ``ch`` are not counted (the headway's leads)."""
    result = 0
    found = -1
    ec = math.cos(ch)
    es = math.sin(ch)
    count = agents.x.shape[1] if upto < 0 else min(upto, agents.x.shape[1])
    for a in range(count):
        dx = agents.x[ti, a] - cx
        dy = agents.y[ti, a] - cy
        moving = agents.static[a] == 0
        r = ego_radius + agents.radius[ti, a] + (grow if moving else 0.0)
        if dx * dx + dy * dy > r * r:
            continue
        if min_cos > -1.0 and moving and agents.cos[ti, a] * ec + agents.sin[ti, a] * es < min_cos:
            continue
        ehw = hw + grow if moving else hw
        if rear_ok and moving and dx * ec + dy * es < 0.0 and abs(-dx * es + dy * ec) < hw:
            continue
        if not boxes_separated(dx, dy, ec, es, hl, ehw, agents.cos[ti, a], agents.sin[ti, a],
                               agents.half_length[ti, a], agents.half_width[a]):
            if moving:
                return 1, a  # CAUSE_COLLISION: the worst, stop looking
            result = 2
            found = a
    return result, found


@njit(cache=True)
def closing_lead(cx, cy, ch, ti, hl, hw, ego_radius, agents, rear_ok, min_cos, upto, ego_speed, min_closing,
                 dt):
    """The headway test with ``headway_closing``: True when a moving agent overlaps the (stretched)
    ego box at time index ``ti`` and the ego closes on it, its speed above the agent's forecast
    speed along the ego's heading by more than ``min_closing`` (m/s). A lead the ego does not
    gain on (crawling ahead as fast, or pulling away) is no time-to-collision risk, which is what
    the gap stands for; the same filters as ``collision`` otherwise."""
    ec = math.cos(ch)
    es = math.sin(ch)
    count = agents.x.shape[1] if upto < 0 else min(upto, agents.x.shape[1])
    for a in range(count):
        if agents.static[a] != 0:
            continue
        dx = agents.x[ti, a] - cx
        dy = agents.y[ti, a] - cy
        r = ego_radius + agents.radius[ti, a]
        if dx * dx + dy * dy > r * r:
            continue
        if min_cos > -1.0 and agents.cos[ti, a] * ec + agents.sin[ti, a] * es < min_cos:
            continue
        if rear_ok and dx * ec + dy * es < 0.0 and abs(-dx * es + dy * ec) < hw:
            continue
        if boxes_separated(dx, dy, ec, es, hl, hw, agents.cos[ti, a], agents.sin[ti, a],
                           agents.half_length[ti, a], agents.half_width[a]):
            continue
        vx, vy = forecast_velocity(ti, a, dt, agents)
        if ego_speed - (vx * ec + vy * es) > min_closing:
            return True
    return False


@njit(cache=True)
def forecast_velocity(ti, a, dt, agents):
    """Agent ``a``'s velocity (vx, vy) at time index ``ti``, from its forecast's last 0.3 s
    (0, 0 at ti = 0)."""
    back = min(3, ti)
    if back == 0:
        return 0.0, 0.0
    return ((agents.x[ti, a] - agents.x[ti - back, a]) / (back * dt),
            (agents.y[ti, a] - agents.y[ti - back, a]) / (back * dt))


@njit(cache=True)
def crossing_speed(ti, a, ch, dt, agents):
    """The speed (m/s) of agent ``a`` at time index ``ti`` when it crosses heading ``ch`` (30 to
    150 degrees off it), else 0: leads, followers and oncoming cars stay in the way, a crossing car
    drives out of it."""
    if agents.static[a] != 0:
        return 0.0
    if abs(agents.cos[ti, a] * math.cos(ch) + agents.sin[ti, a] * math.sin(ch)) > CROSSING_COS:
        return 0.0
    vx, vy = forecast_velocity(ti, a, dt, agents)
    return math.hypot(vx, vy)


@njit(cache=True)
def collides_projected(cx, cy, ch, ti, lead, dt, hl, hw, ego_radius, agents, rear_ok=False, upto=-1):
    """As ``collides`` at time index ``ti``, with every moving agent moved ``lead`` seconds straight
    along its heading at its speed there (estimated over the forecast's last 0.3 s): nuPlan's
    time-to-collision projection, which extends the ego and the agents alike. Against the
    forecast's later poses instead, a straight ego projection in a turn meets the car turning
    beside it in the next lane. Returns 0 or CAUSE_COLLISION (static objects: 0). ``upto``: as
    ``collides``."""
    ec = math.cos(ch)
    es = math.sin(ch)
    count = agents.x.shape[1] if upto < 0 else min(upto, agents.x.shape[1])
    for a in range(count):
        if agents.static[a] != 0 or ti == 0:
            continue
        vx, vy = forecast_velocity(ti, a, dt, agents)
        ac = agents.cos[ti, a]
        asn = agents.sin[ti, a]
        speed = max(0.0, vx * ac + vy * asn)
        dx = agents.x[ti, a] + speed * lead * ac - cx
        dy = agents.y[ti, a] + speed * lead * asn - cy
        r = ego_radius + agents.radius[ti, a]
        if dx * dx + dy * dy > r * r:
            continue
        if rear_ok and dx * ec + dy * es < 0.0 and abs(-dx * es + dy * ec) < hw:
            continue
        ahl = agents.half_length[ti, a]
        if not boxes_separated(dx, dy, ec, es, hl, hw, ac, asn, ahl, agents.half_width[a]):
            return 1
    return 0


@njit(cache=True)
def nearest_ref(ref, x, y, hint):
    """Index of the reference-path point nearest (x, y), searched around ``hint`` (the path is
    sampled every ~0.5 m and the car moves at most a few metres per step); -1 when no path."""
    n = ref.shape[0]
    if n == 0:
        return -1
    lo = max(0, hint - 6)
    hi = min(n - 1, hint + 24)
    return nearest_between(ref, x, y, lo, hi)


@njit(cache=True)
def nearest_between(ref, x, y, lo, hi):
    """Index of the path point nearest (x, y) among rows lo..hi (-1 when the range is empty)."""
    best = -1
    best_d2 = 1e300
    for j in range(lo, hi + 1):
        dx = x - ref[j, 0]
        dy = y - ref[j, 1]
        d2 = dx * dx + dy * dy
        if d2 < best_d2:
            best_d2 = d2
            best = j
    return best


@njit(cache=True)
def nearest_ref_global(ref, x, y):
    """Index of the reference-path point nearest (x, y) over the whole path (once per tick)."""
    return nearest_between(ref, x, y, 0, ref.shape[0] - 1)


@njit(cache=True)
def lateral_offset(ref, j, x, y):
    """Signed distance (left positive) of (x, y) from the reference path at its point ``j``."""
    return -(x - ref[j, 0]) * math.sin(ref[j, 2]) + (y - ref[j, 1]) * math.cos(ref[j, 2])
