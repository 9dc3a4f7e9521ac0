"""Vectorised oriented-box helpers used by the metrics.

Boxes are (cx, cy, heading, length, width) given as broadcastable arrays. Overlap is decided by the
separating axis theorem; touching boxes count as overlapping (like shapely's ``intersects``, which
nuPlan's ``in_collision`` uses)."""

from __future__ import annotations

import numpy as np


def box_corners_array(x, y, heading, length, width) -> np.ndarray:
    """(..., 4, 2) corners in the order front-left, rear-left, rear-right, front-right."""
    x, y, heading, length, width = np.broadcast_arrays(*map(np.asarray, (x, y, heading, length, width)))
    cos, sin = np.cos(heading), np.sin(heading)
    half_l, half_w = 0.5 * length, 0.5 * width
    signs_l = np.array([1.0, -1.0, -1.0, 1.0])
    signs_w = np.array([1.0, 1.0, -1.0, -1.0])
    dl = half_l[..., None] * signs_l
    dw = half_w[..., None] * signs_w
    cx = x[..., None] + dl * cos[..., None] - dw * sin[..., None]
    cy = y[..., None] + dl * sin[..., None] + dw * cos[..., None]
    return np.stack([cx, cy], axis=-1)


def boxes_overlap(ax, ay, ah, al, aw, bx, by, bh, bl, bw) -> np.ndarray:
    """Broadcast boolean: box a intersects box b (separating axis test on the 4 box axes)."""
    dx, dy = np.asarray(bx) - ax, np.asarray(by) - ay
    ca, sa, cb, sb = np.cos(ah), np.sin(ah), np.cos(bh), np.sin(bh)
    # |cos| of the angles between a's and b's axes: projections of half extents.
    cos_ab = np.abs(ca * cb + sa * sb)  # a_long . b_long == a_lat . b_lat (abs)
    sin_ab = np.abs(ca * sb - sa * cb)  # a_long . b_lat == a_lat . b_long (abs)
    hal, haw = 0.5 * np.asarray(al), 0.5 * np.asarray(aw)
    hbl, hbw = 0.5 * np.asarray(bl), 0.5 * np.asarray(bw)
    eps = 1e-9
    # axis a_long
    sep = np.abs(dx * ca + dy * sa) > hal + hbl * cos_ab + hbw * sin_ab + eps
    # axis a_lat
    sep |= np.abs(-dx * sa + dy * ca) > haw + hbl * sin_ab + hbw * cos_ab + eps
    # axis b_long
    sep |= np.abs(dx * cb + dy * sb) > hbl + hal * cos_ab + haw * sin_ab + eps
    # axis b_lat
    sep |= np.abs(-dx * sb + dy * cb) > hbw + hal * sin_ab + haw * cos_ab + eps
    return ~sep


def front_edge_intersects(ex, ey, eh, el, ew, bx, by, bh, bl, bw) -> np.ndarray:
    """The ego's front edge (front-left to front-right segment) intersects box b.

    The segment is a box of zero length centred on the front bumper, so the same separating-axis
    test applies."""
    fx = np.asarray(ex) + 0.5 * np.asarray(el) * np.cos(eh)
    fy = np.asarray(ey) + 0.5 * np.asarray(el) * np.sin(eh)
    return boxes_overlap(fx, fy, eh, 0.0, ew, bx, by, bh, bl, bw)


def project_on_polyline(points: np.ndarray, polyline: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Arc length ``s`` (M,) of the nearest point of the polyline (P, 2) and the distance (M,)."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    start, end = polyline[:-1], polyline[1:]
    seg = end - start
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    cumulative = np.concatenate([[0.0], np.cumsum(seg_len)])
    safe_len2 = np.maximum(seg_len**2, 1e-12)
    rel = points[:, None, :] - start[None, :, :]  # (M, S, 2)
    t = np.clip((rel * seg[None]).sum(-1) / safe_len2, 0.0, 1.0)
    nearest = start[None] + t[..., None] * seg[None]
    dist2 = ((points[:, None, :] - nearest) ** 2).sum(-1)
    best = np.argmin(dist2, axis=1)
    rows = np.arange(points.shape[0])
    s = cumulative[best] + t[rows, best] * seg_len[best]
    return s, np.sqrt(dist2[rows, best])
