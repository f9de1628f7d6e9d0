"""Drivable-area compliance (multiplier): 0 if any ego footprint corner is more than 0.3 m outside the
drivable area (LaneMap.drivable_area: lanes and junctions) in any frame, else 1."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sumo_bridge.metric_core import MAX_OUTSIDE, corners_outside
from sumo_bridge.runlog import RunLog

from ._common import ToDict, ego_corners, ego_valid


@dataclass
class DrivableAreaResult(ToDict):
    value: float
    max_outside_m: float  # worst corner distance outside the drivable area over the run
    first_fail_frame: int | None
    first_fail_t: float | None


def corner_distances_outside(log: RunLog, drivable_area) -> np.ndarray:
    """[T, 4] distance of each ego corner outside `drivable_area` (0 inside; NaN where the ego is absent)."""
    corners = ego_corners(log)
    ok = ego_valid(log)
    out = np.full(corners.shape[:2], np.nan)
    if ok.any():
        out[ok] = corners_outside(drivable_area, corners[ok])
    return out


def drivable_area_compliance(log: RunLog, lanemap=None, *, drivable_area=None,
                             max_outside: float = MAX_OUTSIDE) -> DrivableAreaResult:
    """`drivable_area` (shapely geometry) overrides `lanemap.drivable_area`."""
    area = lanemap.drivable_area if drivable_area is None else drivable_area
    d = corner_distances_outside(log, area)
    worst = np.nanmax(d, axis=1, initial=0.0) if d.size else np.zeros(0)
    bad = np.flatnonzero(worst > max_outside)
    first = int(bad[0]) if len(bad) else None
    return DrivableAreaResult(
        value=0.0 if len(bad) else 1.0,
        max_outside_m=float(worst.max(initial=0.0)),
        first_fail_frame=first,
        first_fail_t=float(log.t[first]) if first is not None else None,
    )
