"""Driving-direction compliance (multiplier): the ego's per-frame progress along its current lane's
baseline, summed over sliding 1 s windows; the worst backward sum m gives 1 (m < 2 m), 0.5 (2 <= m < 6),
0 (m >= 6 m).

The window is nuplan-devkit's: at frame i the sum of progress[max(0, i - n) : i + 1], with n = 1 s / dt;
that is n + 1 frames (11 at 0.1 s, 1.1 s of steps), cut at the log's start (the first frames sum what
there is)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sumo_bridge.metric_core import COMPLIANT_M, VIOLATION_M  # noqa: F401 (re-exported)
from sumo_bridge.metric_core import lanes_for_direction, progress_on_lanes, window_sums
from sumo_bridge.metric_core import DIRECTION_WINDOW_S as WINDOW_S
from sumo_bridge.metric_core import direction_score as _direction_score
from sumo_bridge.runlog import RunLog

from ._common import ToDict, ego_valid


@dataclass
class DrivingDirectionResult(ToDict):
    value: float
    worst_backward_m: float  # largest backward progress within any window (>= 0)
    worst_window_end_frame: int | None


def direction_score(worst_backward_m: float) -> float:
    """1 (below COMPLIANT_M backward), 0.5 (below VIOLATION_M), else 0."""
    return float(_direction_score(worst_backward_m))


def ego_lanes_for_direction(log: RunLog, lanemap) -> np.ndarray:
    """[T] lane each frame: the lane nearest the ego centre regardless of heading (so driving against a
    lane's direction shows as backward progress); on junctions, where internal lanes overlap, the
    heading-aware match."""
    e = log.ego_index
    ok = ego_valid(log)
    lanes = np.full(log.num_steps, -1, int)
    if not ok.any():
        return lanes
    xy = np.stack([log.x[ok, e], log.y[ok, e]], -1)
    lanes[ok] = lanes_for_direction(lanemap, xy, log.heading[ok, e])
    return lanes


def progress_along_lanes(log: RunLog, lanemap, lanes: np.ndarray | None = None) -> np.ndarray:
    """[T] progress (m) from frame t-1 to t along frame t's lane (0 at t=0 and where no lane)."""
    e = log.ego_index
    lanes = ego_lanes_for_direction(log, lanemap) if lanes is None else lanes
    T = log.num_steps
    prog = np.zeros(T)
    ok = ego_valid(log)
    idx = np.flatnonzero((lanes[1:] >= 0) & ok[1:] & ok[:-1]) + 1
    if len(idx):
        xy = np.stack([log.x[:, e], log.y[:, e]], -1)
        prog[idx] = progress_on_lanes(lanemap, xy[idx - 1], xy[idx], lanes[idx])
    return prog


def driving_direction_compliance(log: RunLog, lanemap=None, *, progress: np.ndarray | None = None,
                                 window_s: float = WINDOW_S) -> DrivingDirectionResult:
    """`progress`: [T] per-frame progress along the lane, overriding the map-based one."""
    prog = progress_along_lanes(log, lanemap) if progress is None else np.asarray(progress, float)
    n = max(1, int(round(window_s / log.dt)))
    sums = window_sums(prog, n)  # sums[i] = prog[max(0, i - n) : i + 1]
    i = int(np.argmin(sums)) if len(sums) else 0
    worst = max(0.0, -float(sums[i])) if len(sums) else 0.0
    return DrivingDirectionResult(
        value=direction_score(worst),
        worst_backward_m=worst,
        worst_window_end_frame=i if worst > 0 else None,
    )
