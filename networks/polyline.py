"""A polyline with arc-length coordinates: projection of many points at once and its inverse.

Used where a path spans several lanes (a route), which LaneMap's per-lane Frenet frame cannot.
"""
from __future__ import annotations

import numpy as np


class Polyline:
    def __init__(self, points: np.ndarray):
        pts = np.asarray(points, float)
        keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6])
        pts = pts[keep]
        if len(pts) < 2:
            raise ValueError("a polyline needs two distinct points")
        self.points = pts
        seg = np.diff(pts, axis=0)
        self.seg_len = np.linalg.norm(seg, axis=1)
        self.seg_dir = seg / self.seg_len[:, None]
        self.s = np.concatenate([[0.0], np.cumsum(self.seg_len)])

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def project(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc length s and signed lateral offset d (> 0 left) of points [N, 2]; the ends extend straight."""
        xy = np.atleast_2d(np.asarray(xy, float))
        rel = xy[:, None, :] - self.points[None, :-1, :]  # [N, S, 2]
        along = np.einsum("nsk,sk->ns", rel, self.seg_dir)
        n_seg = len(self.seg_len)
        lo = np.zeros(n_seg)
        hi = self.seg_len.copy()
        lo[0], hi[-1] = -np.inf, np.inf
        t = np.clip(along, lo, hi)
        foot = self.points[None, :-1, :] + t[..., None] * self.seg_dir[None]
        dist = np.linalg.norm(xy[:, None, :] - foot, axis=-1)
        best = np.argmin(dist, axis=1)
        idx = np.arange(len(xy))
        tb = t[idx, best]
        r = rel[idx, best]
        u = self.seg_dir[best]
        d = u[:, 0] * r[:, 1] - u[:, 1] * r[:, 0]
        return self.s[best] + tb, d

    def at(self, s: np.ndarray, d: np.ndarray | float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Points [N, 2] and headings [N] at arc lengths s with lateral offsets d."""
        s = np.atleast_1d(np.asarray(s, float))
        i = np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, len(self.seg_len) - 1)
        u = self.seg_dir[i]
        base = self.points[i] + (s - self.s[i])[:, None] * u
        normal = np.stack([-u[:, 1], u[:, 0]], axis=1)
        heading = np.arctan2(u[:, 1], u[:, 0])
        return base + np.asarray(d, float).reshape(-1, 1) * normal if np.ndim(d) else base + d * normal, heading
