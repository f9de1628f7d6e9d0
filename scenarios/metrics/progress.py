"""Ego progress along the expert's route (weighted) and making progress (multiplier).

ratio = min(1, max(ego, 2 m) / max(expert, 2 m)), both measured along the expert's path polyline
(ego: arc length of its last position minus its first; expert: the polyline's length); 0 if the ego's
progress is below -2 m. Making progress needs ratio >= 0.2.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sumo_bridge.metric_core import MAKING_PROGRESS_RATIO, MIN_PROGRESS_M, arc_length_along, path_length  # noqa: F401
from sumo_bridge.metric_core import clean_polyline as _clean_polyline
from sumo_bridge.metric_core import progress_ratio as _progress_ratio

from ._common import ToDict


@dataclass
class ProgressResult(ToDict):
    value: float  # the ratio
    making_progress: float  # multiplier, 1 or 0
    ego_progress_m: float
    expert_progress_m: float
    expert_available: bool = True


def progress_ratio(ego_progress: float, expert_progress: float) -> float:
    return float(_progress_ratio(ego_progress, expert_progress))


def ego_progress_along_expert(ego_xy: np.ndarray, expert_xy: np.ndarray | None) -> ProgressResult:
    """`ego_xy` [T, 2] and `expert_xy` [T', 2] in the same reference point (box centres in the run log).
    `expert_xy` None: no expert known, the ego's own path is the reference (ratio 1, flagged)."""
    ego = _clean_polyline(ego_xy)
    if expert_xy is None:
        d = path_length(ego)
        return ProgressResult(1.0, 1.0, d, d, expert_available=False)
    expert = _clean_polyline(expert_xy)
    if len(ego):
        s = arc_length_along(expert, ego[[0, -1]])
        ego_m = float(s[1] - s[0])
    else:
        ego_m = 0.0
    expert_m = path_length(expert)
    ratio = progress_ratio(ego_m, expert_m)
    return ProgressResult(ratio, 1.0 if ratio >= MAKING_PROGRESS_RATIO else 0.0, ego_m, expert_m)
