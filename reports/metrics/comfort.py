"""ego_is_comfortable: six Savitzky-Golay smoothed signals, each strictly inside its bound.

nuPlan filters the accelerations with a window of 8; an even window makes scipy evaluate the
fit half a sample off centre, so we use the odd window 7 (the nearest odd window not wider than
nuPlan's). Lateral acceleration is the real one, speed * yaw rate (nuPlan's closed-loop motion
model writes 0 there, so its check almost never fails)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_filter

from .tracks import EgoTrack

ACCEL_WINDOW, ACCEL_POLY = 7, 2
JERK_WINDOW, JERK_POLY = 15, 2
YAW_WINDOW, YAW_RATE_POLY, YAW_ACCEL_POLY = 5, 2, 3

LON_ACCEL_BOUNDS = (-4.05, 2.40)  # m/s^2
MAX_ABS_LAT_ACCEL = 4.89  # m/s^2
MAX_ABS_LON_JERK = 4.13  # m/s^3
MAX_ABS_JERK = 8.37  # m/s^3
MAX_ABS_YAW_RATE = 0.95  # rad/s
MAX_ABS_YAW_ACCEL = 1.93  # rad/s^2


def _savgol(values: np.ndarray, window: int, poly: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    """scipy's filter with the window shrunk (kept odd, > poly) for short histories."""
    n = values.shape[0]
    window = min(window, n if n % 2 == 1 else n - 1)
    if window <= poly:
        # Too few samples for the polynomial: finite differences are the best we can do.
        out = values.astype(float)
        for _ in range(deriv):
            out = np.gradient(out, delta) if out.shape[0] > 1 else np.zeros_like(out)
        return out
    return savgol_filter(values, window, poly, deriv=deriv, delta=delta)


@dataclass(frozen=True)
class ComfortSignals:
    lon_accel: np.ndarray
    lat_accel: np.ndarray
    lon_jerk: np.ndarray
    jerk: np.ndarray
    yaw_rate: np.ndarray
    yaw_accel: np.ndarray


def comfort_signals(ego: EgoTrack) -> ComfortSignals:
    dt = ego.dt
    heading = np.unwrap(ego.heading)
    yaw_rate = _savgol(heading, YAW_WINDOW, YAW_RATE_POLY, deriv=1, delta=dt)
    yaw_accel = _savgol(heading, YAW_WINDOW, YAW_ACCEL_POLY, deriv=2, delta=dt)
    raw_accel = ego.acceleration
    if not np.all(np.isfinite(raw_accel)):
        raw_accel = np.gradient(ego.speed, dt)  # no recorded acceleration: differentiate the speed
    lon_accel = _savgol(raw_accel, ACCEL_WINDOW, ACCEL_POLY)
    lat_accel = _savgol(ego.speed * yaw_rate, ACCEL_WINDOW, ACCEL_POLY)
    lon_jerk = _savgol(lon_accel, JERK_WINDOW, JERK_POLY, deriv=1, delta=dt)
    jerk = _savgol(np.hypot(lon_accel, lat_accel), JERK_WINDOW, JERK_POLY, deriv=1, delta=dt)
    return ComfortSignals(lon_accel, lat_accel, lon_jerk, jerk, yaw_rate, yaw_accel)


@dataclass(frozen=True)
class Comfort:
    score: float
    signals: ComfortSignals
    extremes: dict
    failing_signals: tuple
    first_failure_s: float


def failing_frames(sig: ComfortSignals) -> dict[str, np.ndarray]:
    """{signal: (F,) bool}: the frames where each signal is outside its bound (the metric's rule)."""
    return {
        "lon_accel": (sig.lon_accel <= LON_ACCEL_BOUNDS[0]) | (sig.lon_accel >= LON_ACCEL_BOUNDS[1]),
        "lat_accel": np.abs(sig.lat_accel) >= MAX_ABS_LAT_ACCEL,
        "lon_jerk": np.abs(sig.lon_jerk) >= MAX_ABS_LON_JERK,
        "jerk": np.abs(sig.jerk) >= MAX_ABS_JERK,
        "yaw_rate": np.abs(sig.yaw_rate) >= MAX_ABS_YAW_RATE,
        "yaw_accel": np.abs(sig.yaw_accel) >= MAX_ABS_YAW_ACCEL,
    }


# frames from each end where a signal's filter window runs past the data (scipy's 'interp' edge)
EDGE_FRAMES = {"lon_accel": ACCEL_WINDOW // 2, "lat_accel": ACCEL_WINDOW // 2 + YAW_WINDOW // 2,
               "lon_jerk": ACCEL_WINDOW // 2 + JERK_WINDOW // 2, "jerk": ACCEL_WINDOW // 2 + JERK_WINDOW // 2,
               "yaw_rate": YAW_WINDOW // 2, "yaw_accel": YAW_WINDOW // 2}


def failure_episodes(ego: EgoTrack, sig: ComfortSignals | None = None) -> list[dict]:
    """Every stretch of frames where one signal is outside its bound, in time order: signal, first
    and last frame, time (s), the peak value, and ``edge``: the stretch lies within the filter's
    half window of the first or last frame (an edge effect of the smoothing more than a manoeuvre;
    the metric counts it all the same)."""
    sig = sig or comfort_signals(ego)
    out = []
    for name, mask in failing_frames(sig).items():
        values = getattr(sig, name)
        padded = np.concatenate([[False], mask, [False]])
        starts = np.flatnonzero(padded[1:] & ~padded[:-1])
        ends = np.flatnonzero(~padded[1:] & padded[:-1]) - 1
        edge = EDGE_FRAMES[name]
        for first, last in zip(starts.tolist(), ends.tolist(), strict=True):
            stretch = values[first:last + 1]
            peak = float(stretch[int(np.argmax(np.abs(stretch)))])
            out.append({"signal": name, "frame": int(first), "last": int(last),
                        "time_s": float(ego.time[first]), "peak": peak,
                        "edge": bool(last < edge or first >= len(mask) - edge)})
    return sorted(out, key=lambda e: (e["frame"], e["signal"]))


def ego_is_comfortable(ego: EgoTrack) -> Comfort:
    sig = comfort_signals(ego)
    failing_by_signal = failing_frames(sig)
    failing = np.zeros(ego.num_frames, dtype=bool)
    for mask in failing_by_signal.values():
        failing |= mask
    extremes = {
        "min_lon_accel": float(sig.lon_accel.min()), "max_lon_accel": float(sig.lon_accel.max()),
        "max_abs_lat_accel": float(np.abs(sig.lat_accel).max()),
        "max_abs_lon_jerk": float(np.abs(sig.lon_jerk).max()), "max_abs_jerk": float(np.abs(sig.jerk).max()),
        "max_abs_yaw_rate": float(np.abs(sig.yaw_rate).max()),
        "max_abs_yaw_accel": float(np.abs(sig.yaw_accel).max()),
    }
    names = tuple(name for name, mask in failing_by_signal.items() if mask.any())
    first = float(ego.time[int(np.argmax(failing))]) if failing.any() else float("nan")
    return Comfort(0.0 if failing.any() else 1.0, sig, extremes, names, first)
