"""Helpers shared by the metrics: the ego's series, footprints, bearings, overlaps, JSON conversion."""
from __future__ import annotations

import math
from dataclasses import fields, is_dataclass

import numpy as np

from sumo_bridge.geometry import box_corners, boxes_overlap
from sumo_bridge.metric_core import STOPPED_SPEED, bearings, wrap_angle  # noqa: F401 (re-exported)
from sumo_bridge.runlog import RunLog
from sumo_bridge.vehicle import center_to_rear_axle


def ego_valid(log: RunLog) -> np.ndarray:
    """[T] bool: frames where the ego's state is present (finite)."""
    e = log.ego_index
    return np.isfinite(log.x[:, e]) & np.isfinite(log.y[:, e]) & np.isfinite(log.heading[:, e])


def agent_valid(log: RunLog) -> np.ndarray:
    """[T, N] bool: agent present (finite pose)."""
    return np.isfinite(log.x) & np.isfinite(log.y) & np.isfinite(log.heading)


def ego_corners(log: RunLog) -> np.ndarray:
    """[T, 4, 2] ego footprint corners (front-left, rear-left, rear-right, front-right)."""
    e = log.ego_index
    return box_corners(log.x[:, e], log.y[:, e], log.heading[:, e], log.length[e], log.width[e])


def all_corners(log: RunLog) -> np.ndarray:
    """[T, N, 4, 2] footprint corners of every agent (NaN where absent)."""
    return box_corners(log.x, log.y, log.heading, log.length[None, :], log.width[None, :])


def bearings_from_rear_axle(log: RunLog) -> np.ndarray:
    """[T, N] angle of each agent's box centre seen from the ego's rear axle, relative to the ego heading."""
    e = log.ego_index
    rx, ry = center_to_rear_axle(log.x[:, e], log.y[:, e], log.heading[:, e], log.ego_params)
    return bearings(rx[:, None], ry[:, None], log.heading[:, e][:, None], log.x, log.y)


def overlaps(log: RunLog, agent: int, corners: np.ndarray | None = None) -> np.ndarray:
    """[T, N] bool: does agent j's box overlap `agent`'s box at frame t (column `agent` False, absent agents
    False). `corners`: precomputed `all_corners(log)`. Only agents within the sum of bounding-circle radii
    are tested: most pairs are far apart, and the separating-axis test is the cost."""
    T, N = log.x.shape
    a = agent
    out = np.zeros((T, N), bool)
    corners = all_corners(log) if corners is None else corners
    valid = agent_valid(log)
    radius = 0.5 * np.hypot(log.length, log.width)
    with np.errstate(invalid="ignore"):
        dist = np.hypot(log.x - log.x[:, a : a + 1], log.y - log.y[:, a : a + 1])
        near = valid & valid[:, a : a + 1] & (dist <= radius[None, :] + radius[a] + 1e-6)
    near[:, a] = False
    for t in np.flatnonzero(near.any(1)):
        js = np.flatnonzero(near[t])
        out[t, js] = boxes_overlap(corners[t, a][None], corners[t, js])[0]
    return out


def ego_overlaps(log: RunLog) -> np.ndarray:
    """[T, N] bool: `overlaps` of the ego's box (the metrics' common case)."""
    return overlaps(log, log.ego_index)


def first_overlap_frames(log: RunLog, overlaps: np.ndarray | None = None) -> np.ndarray:
    """[N] int: first frame each agent overlaps the ego, -1 if never."""
    ov = ego_overlaps(log) if overlaps is None else overlaps
    first = np.where(ov.any(0), ov.argmax(0), -1)
    return first


def jsonable(obj):
    """Plain-Python, JSON-serialisable copy: numpy scalars/arrays unpacked, inf/NaN -> None."""
    if is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: jsonable(getattr(obj, f.name)) for f in fields(obj)}
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, np.str_):
        return str(obj)
    return obj


class ToDict:
    """Mixin: `to_dict()` -> JSON-serialisable dict of the dataclass fields."""

    def to_dict(self) -> dict:
        return jsonable(self)
