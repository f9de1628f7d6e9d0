"""Speed-limit compliance (weighted): 1 - integral of over-speed / (2.23 m/s x duration), floored at 0.
The integral is nuplan-devkit's plain sum, sum(over-speed) x dt (dt the mean frame spacing), not a
trapezoid; the duration is last minus first frame time. A log of one frame (duration 0) scores 1, as in
the devkit. The limit is the ego lane's; on an internal (junction/connector) lane, the max of its
neighbours' (predecessors and successors). Frames without a lane are not judged."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sumo_bridge.runlog import RunLog

from ._common import ToDict, ego_valid
from .occupancy import EgoOccupancy, match_ego_lanes

MAX_OVERSPEED = 2.23  # m/s


@dataclass
class SpeedLimitResult(ToDict):
    value: float
    max_overspeed: float  # m/s
    overspeed_integral: float  # m
    duration: float  # s
    first_violation_frame: int | None


def lane_speed_limits(lanemap) -> np.ndarray:
    """[L] effective limit per lane: internal lanes take the max of their neighbours' (if they have any)."""
    lim = np.asarray(lanemap.speed_limit, float).copy()
    internal = np.asarray(lanemap.is_internal, bool)
    for l in np.flatnonzero(internal):
        nb = [int(v) for v in list(lanemap.predecessors[l]) + list(lanemap.successors[l])]
        nb = [v for v in nb if not internal[v]] or nb
        if nb:
            lim[l] = max(float(np.max(np.asarray(lanemap.speed_limit, float)[nb])), 0.0)
    return lim


def speed_limit_compliance(log: RunLog, lanemap=None, *, occupancy: EgoOccupancy | None = None,
                           limit: np.ndarray | float | None = None,
                           max_overspeed: float = MAX_OVERSPEED) -> SpeedLimitResult:
    """`limit`: [T] (or scalar) speed limit per frame overriding the map's (NaN/inf: none)."""
    e = log.ego_index
    T = log.num_steps
    if limit is None:
        lanes = occupancy.lane if occupancy is not None else match_ego_lanes(log, lanemap)
        lim = lane_speed_limits(lanemap)
        limit = np.where(lanes >= 0, lim[np.maximum(lanes, 0)], np.inf)
    limit = np.broadcast_to(np.asarray(limit, float), (T,))
    v = np.abs(np.nan_to_num(log.speed[:, e]))
    ok = ego_valid(log) & np.isfinite(log.speed[:, e])
    with np.errstate(invalid="ignore"):
        over = np.where(ok & np.isfinite(limit), np.maximum(0.0, v - limit), 0.0)
    span = np.flatnonzero(ok)
    sl = slice(span[0], span[-1] + 1) if len(span) else slice(0, 0)
    t = log.t[sl]
    duration = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    if duration > 0:
        integral = float(np.sum(over[sl]) * np.mean(np.diff(t)))
        value = max(0.0, 1.0 - integral / (max(max_overspeed, 1e-3) * duration))
    else:  # a single frame: no duration to judge (the devkit scores 1)
        integral = 0.0
        value = 1.0
    bad = np.flatnonzero(over > 1e-9)
    return SpeedLimitResult(
        value=float(value), max_overspeed=float(over.max(initial=0.0)), overspeed_integral=integral,
        duration=duration, first_violation_frame=int(bad[0]) if len(bad) else None,
    )
