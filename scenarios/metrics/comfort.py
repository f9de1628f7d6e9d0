"""Comfort (weighted, 1 or 0): every smoothed signal strictly within nuPlan's bounds over the whole run.

Signals over the ego's (contiguous) valid frames, as nuplan-devkit's `state_extractors.py` computes them:
scipy `savgol_filter` with windows in *samples* (not seconds), its default `mode="interp"` at the ends
(the polynomial of the first/last full window evaluated there), derivatives with `delta = dt`, every
signal rounded to 8 decimals.

  lon_accel  the logged acceleration, smoothed: window 8, polyorder 2
  lon_jerk   d lon_accel / dt: window 15, polyorder 2
  yaw_rate   d unwrap(heading) / dt: window 5, polyorder 2 (the devkit's extractor has a window
             parameter of 15 but does not pass it on, so its derivative helper's 5 applies)
  yaw_accel  d^2 unwrap(heading) / dt^2: window 5, polyorder 3 (the heading's second derivative, not a
             derivative of the smoothed yaw rate)
  lat_accel  speed x yaw_rate
  jerk       d |(lon_accel, lat_accel)| / dt: window 15, polyorder 2

The even window 8 is the devkit's: scipy (>= 1.8; before, even windows raised) then fits over 8 samples
and, in the interior, reports the fit at t + dt/2 (pos 3.5: half a sample ahead); in the `interp` ends at
the sample itself. We call scipy the same way, so the same half-sample lead results.

Deliberate, stricter departure: lateral acceleration. The devkit reads the logged centre acceleration's
lateral component; its closed-loop ego is a rear-axle kinematic bicycle, whose logged lateral acceleration
is ~0 by construction, so its lateral bound never bites. Here it is speed x yaw rate, the centripetal
acceleration the ego really has; the magnitude jerk uses it too (the devkit's differentiates the
rear-axle acceleration's magnitude, i.e. |lon_accel| for its bicycle). The logged longitudinal
acceleration is the rear axle's; the devkit's box-centre value adds -yaw_rate^2 x 1.46 m (the rear axle to
box centre; < 0.02 m/s^2 at a lane change's yaw rates), left out.

The first frame's logged acceleration is not a measurement here: the controlled ego's is the controller's
initial 0 (`ControlledVehicle.accel`), while the devkit's first state carries the recorded one.
Smoothed as it is, that 0 in front of a braking run would read as a start-up jerk (1.25 m/s^3 per m/s^2 of
the true acceleration; 3.8 m/s^3 at -3 m/s^2). It takes the second frame's value instead.

Short logs: a window is cut to the log's length (as the devkit does); with fewer samples than the
polyorder + 1 (the devkit raises there) the polyorder drops to samples - 1, and a derivative of higher
order than that is 0.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from sumo_bridge.metric_core import ACCEL_FILTER, DECIMALS, JERK_FILTER, YAW_ACCEL_FILTER, YAW_RATE_FILTER  # noqa: F401
from sumo_bridge.metric_core import COMFORT_BOUNDS as BOUNDS
from sumo_bridge.metric_core import comfort_signals as _signals
from sumo_bridge.metric_core import comfort_violations, savgol  # noqa: F401
from sumo_bridge.runlog import RunLog

from ._common import ToDict, ego_valid


@dataclass
class ComfortResult(ToDict):
    value: float
    extremes: dict[str, float] = field(default_factory=dict)  # the signal's value farthest from zero
    failed: list[str] = field(default_factory=list)
    first_fail_frame: dict[str, int] = field(default_factory=dict)


def comfort_signals(log: RunLog) -> dict[str, np.ndarray]:
    """The six smoothed signals over the ego's (contiguous) valid frames."""
    e = log.ego_index
    ok = np.flatnonzero(ego_valid(log) & np.isfinite(log.speed[:, e]))
    if len(ok) == 0:
        return {k: np.zeros(0) for k in BOUNDS}
    sl = slice(ok[0], ok[-1] + 1)
    return _signals(log.speed[sl, e], log.accel[sl, e], log.heading[sl, e], log.dt)


def comfort(log: RunLog) -> ComfortResult:
    sig = comfort_signals(log)
    ok = np.flatnonzero(ego_valid(log) & np.isfinite(log.speed[:, log.ego_index]))
    start = int(ok[0]) if len(ok) else 0
    extremes, failed, first = {}, [], {}
    violations = comfort_violations(sig)
    for name in BOUNDS:
        s = sig[name]
        extremes[name] = float(s[np.argmax(np.abs(s))]) if len(s) else 0.0
        bad = np.flatnonzero(violations[name])
        if len(bad):
            failed.append(name)
            first[name] = start + int(bad[0])
    return ComfortResult(value=0.0 if failed else 1.0, extremes=extremes, failed=failed, first_fail_frame=first)
