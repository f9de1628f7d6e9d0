"""Comfort (weighted, 1 or 0): every smoothed signal within nuPlan's bounds over the whole run.

Signals from the ego's heading and speed series (box centre), Savitzky-Golay derivatives (scipy). At the
ends, where a centred window does not fit, each signal holds the value of the first/last full window
(no padding, no polynomial extrapolation), so smoothing creates no spikes there; a constant-acceleration
run is exact everywhere.
  a_lon     d speed / dt                  (window 0.7 s, quadratic)
  jerk_lon  d a_lon / dt                  (window 1.5 s, quadratic)
  yaw_rate  d unwrap(heading) / dt        (window 1.5 s, quadratic)
  yaw_accel d yaw_rate / dt               (window 1.5 s, quadratic)
  a_lat     speed x yaw_rate
  jerk      d |(a_lon, a_lat)| / dt       (window 1.5 s, quadratic)
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.signal import savgol_filter

from sumo_bridge.runlog import RunLog

from ._common import ToDict, ego_valid

BOUNDS = {  # (lower, upper), strict
    "lon_accel": (-4.05, 2.40),
    "lat_accel": (-4.89, 4.89),
    "yaw_rate": (-0.95, 0.95),
    "yaw_accel": (-1.93, 1.93),
    "lon_jerk": (-4.13, 4.13),
    "jerk": (-8.37, 8.37),
}
ACCEL_WINDOW_S = 0.7
DERIV_WINDOW_S = 1.5
POLY_ORDER = 2


@dataclass
class ComfortResult(ToDict):
    value: float
    extremes: dict[str, float] = field(default_factory=dict)  # the signal's value farthest from zero
    failed: list[str] = field(default_factory=list)
    first_fail_frame: dict[str, int] = field(default_factory=dict)


def _window(seconds: float, dt: float, n: int, polyorder: int) -> int | None:
    w = int(round(seconds / dt))
    w = min(w, n)
    if w % 2 == 0:
        w -= 1
    return w if w > polyorder else None


def _deriv(y: np.ndarray, dt: float, seconds: float, polyorder: int = POLY_ORDER) -> np.ndarray:
    w = _window(seconds, dt, len(y), polyorder)
    if w is None:  # too short to fit: plain finite differences
        return np.gradient(y, dt) if len(y) > 1 else np.zeros_like(y)
    d = savgol_filter(y, w, polyorder, deriv=1, delta=dt, mode="interp")
    h = w // 2
    if h:
        d[:h], d[-h:] = d[h], d[-h - 1]
    return d


def comfort_signals(log: RunLog) -> dict[str, np.ndarray]:
    """The six smoothed signals over the ego's (contiguous) valid frames."""
    e = log.ego_index
    ok = np.flatnonzero(ego_valid(log) & np.isfinite(log.speed[:, log.ego_index]))
    if len(ok) == 0:
        return {k: np.zeros(0) for k in BOUNDS}
    sl = slice(ok[0], ok[-1] + 1)
    dt = log.dt
    v = np.nan_to_num(log.speed[sl, e])
    yaw = np.unwrap(np.nan_to_num(log.heading[sl, e]))
    a_lon = _deriv(v, dt, ACCEL_WINDOW_S)
    yaw_rate = _deriv(yaw, dt, DERIV_WINDOW_S)
    a_lat = v * yaw_rate
    return {
        "lon_accel": a_lon,
        "lat_accel": a_lat,
        "yaw_rate": yaw_rate,
        "yaw_accel": _deriv(yaw_rate, dt, DERIV_WINDOW_S),
        "lon_jerk": _deriv(a_lon, dt, DERIV_WINDOW_S),
        "jerk": _deriv(np.hypot(a_lon, a_lat), dt, DERIV_WINDOW_S),
    }


def comfort(log: RunLog) -> ComfortResult:
    sig = comfort_signals(log)
    start = int(np.flatnonzero(ego_valid(log))[0]) if ego_valid(log).any() else 0
    extremes, failed, first = {}, [], {}
    for name, (lo, hi) in BOUNDS.items():
        s = sig[name]
        extremes[name] = float(s[np.argmax(np.abs(s))]) if len(s) else 0.0
        bad = np.flatnonzero((s <= lo) | (s >= hi))
        if len(bad):
            failed.append(name)
            first[name] = start + int(bad[0])
    return ComfortResult(value=0.0 if failed else 1.0, extremes=extremes, failed=failed, first_fail_frame=first)
