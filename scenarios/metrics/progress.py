"""Ego progress along the expert's route (weighted) and making progress (multiplier).

ratio = min(1, max(ego, 2 m) / max(expert, 2 m)), both measured along the expert's path polyline
(ego: arc length of its last position minus its first; expert: the polyline's length); 0 if the ego's
progress is below -2 m. Making progress needs ratio >= 0.2.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._common import ToDict

MIN_PROGRESS_M = 2.0
MAKING_PROGRESS_RATIO = 0.2


@dataclass
class ProgressResult(ToDict):
    value: float  # the ratio
    making_progress: float  # multiplier, 1 or 0
    ego_progress_m: float
    expert_progress_m: float
    expert_available: bool = True


def _clean_polyline(xy: np.ndarray) -> np.ndarray:
    xy = np.asarray(xy, float).reshape(-1, 2)
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    if len(xy) > 1:
        keep = np.concatenate([[True], np.linalg.norm(np.diff(xy, axis=0), axis=1) > 1e-9])
        xy = xy[keep]
    return xy


def arc_length_along(path_xy: np.ndarray, points: np.ndarray) -> np.ndarray:
    """[P] arc length of each point's projection onto the polyline `path_xy` [S, 2]; the first and last
    segments are extended so points before the start (after the end) get negative (beyond-length) values."""
    path = _clean_polyline(path_xy)
    pts = np.asarray(points, float).reshape(-1, 2)
    if len(path) < 2:
        return np.zeros(len(pts))
    a, b = path[:-1], path[1:]
    seg = b - a
    seg_len = np.linalg.norm(seg, axis=1)
    s0 = np.concatenate([[0.0], np.cumsum(seg_len)])[:-1]
    u = np.einsum("psd,sd->ps", pts[:, None, :] - a[None], seg) / seg_len**2  # [P, S]
    lo = np.zeros(len(seg)); lo[0] = -np.inf
    hi = np.ones(len(seg)); hi[-1] = np.inf
    u = np.clip(u, lo, hi)
    foot = a[None] + u[..., None] * seg[None]
    dist = np.linalg.norm(pts[:, None, :] - foot, axis=-1)
    k = np.argmin(dist, axis=1)
    r = np.arange(len(pts))
    return s0[k] + u[r, k] * seg_len[k]


def path_length(xy: np.ndarray) -> float:
    p = _clean_polyline(xy)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def progress_ratio(ego_progress: float, expert_progress: float) -> float:
    if ego_progress < -MIN_PROGRESS_M:
        return 0.0
    return float(min(1.0, max(ego_progress, MIN_PROGRESS_M) / max(expert_progress, MIN_PROGRESS_M)))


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
