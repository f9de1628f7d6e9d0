"""Flat segment tables over many polylines: the vectorised core behind LaneMap.

Every polyline is cut into segments no longer than ``max_len`` and stored in one set of arrays,
with a KD-tree over segment midpoints, so a query for N points is a few numpy passes instead of
N Python loops. Each segment also carries the (bisector) normals at its two ends; interpolating
them gives a lateral frame that is continuous across vertices, which makes the (s, d) <-> (x, y)
maps exact inverses of each other and headings continuous.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

EPS = 1e-9
_SX, _SY, _VX, _VY, _UX, _UY, _L, _INV_L2, _INV_L, _S0, _N0X, _N0Y, _DNX, _DNY, _FIRST, _LAST = range(16)
_NCOLS = 16


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """z of the 2-D cross product, row-wise."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _unit(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(norm > EPS, v / np.maximum(norm, EPS), fallback)


@dataclass(eq=False)
class SegmentTable:
    """Segments of P polylines; segments of polyline p are rows offsets[p]:offsets[p+1]."""

    start: np.ndarray  # [S,2]
    vec: np.ndarray  # [S,2] end - start
    length: np.ndarray  # [S]
    unit: np.ndarray  # [S,2] direction (fallback +x for zero length)
    s0: np.ndarray  # [S] arc length at the segment start within its polyline
    owner: np.ndarray  # [S] polyline index
    n0: np.ndarray  # [S,2] unit normal (left) at the start vertex, bisector with the previous segment
    n1: np.ndarray  # [S,2] same at the end vertex
    first: np.ndarray  # [S] bool, first segment of its polyline
    last: np.ndarray  # [S] bool
    offsets: np.ndarray  # [P+1]
    total: np.ndarray  # [P] polyline length
    global_s0: np.ndarray  # [S] increasing key base[owner] + s0, for searchsorted by (polyline, s)
    base: np.ndarray  # [P]
    tree: cKDTree
    half_max: float  # half the longest segment: midpoint search radius margin

    @classmethod
    def build(cls, polylines: list[np.ndarray], max_len: float) -> SegmentTable:
        """Cut polylines into segments of at most max_len; every polyline gets at least one segment."""
        sizes = np.array([len(p) for p in polylines], dtype=np.intp)
        pts = np.concatenate([np.asarray(p, dtype=float).reshape(-1, 2) for p in polylines])
        pid = np.repeat(np.arange(len(polylines)), sizes)
        a, b, own = pts[:-1], pts[1:], pid[:-1]
        seglen = np.linalg.norm(b - a, axis=1)
        keep = (pid[:-1] == pid[1:]) & (seglen > 1e-6)
        # polylines left without any segment (single or duplicate points) get one of zero length
        empty = np.setdiff1d(np.arange(len(polylines)), own[keep])
        first_pt = np.cumsum(sizes) - sizes
        a = np.concatenate([a[keep], pts[first_pt[empty]]])
        b = np.concatenate([b[keep], pts[first_pt[empty]]])
        own = np.concatenate([own[keep], empty])
        order = np.argsort(own, kind="stable")
        a, b, own = a[order], b[order], own[order]
        # subdivide long segments
        k = np.maximum(1, np.ceil(np.linalg.norm(b - a, axis=1) / max_len)).astype(np.intp)
        rep = np.repeat(np.arange(len(a)), k)
        j = np.arange(len(rep)) - np.repeat(np.cumsum(k) - k, k)
        f0 = (j / k[rep])[:, None]
        f1 = ((j + 1) / k[rep])[:, None]
        d = b[rep] - a[rep]
        start, vec, owner = a[rep] + f0 * d, (f1 - f0) * d, own[rep]
        length = np.linalg.norm(vec, axis=1)
        first = np.r_[True, owner[1:] != owner[:-1]]
        last = np.r_[owner[1:] != owner[:-1], True]
        unit = _unit(vec, np.array([1.0, 0.0]))
        normal = np.stack([-unit[:, 1], unit[:, 0]], axis=1)
        prev_n = np.where(first[:, None], normal, np.roll(normal, 1, axis=0))
        next_n = np.where(last[:, None], normal, np.roll(normal, -1, axis=0))
        n0 = _unit(normal + prev_n, normal)
        n1 = _unit(normal + next_n, normal)
        cum = np.cumsum(length) - length
        offsets = np.searchsorted(owner, np.arange(len(polylines) + 1))
        s0 = cum - cum[offsets[:-1]][owner]
        total = np.bincount(owner, weights=length, minlength=len(polylines))
        base = np.cumsum(total + 1.0) - (total + 1.0)
        return cls(
            start=start, vec=vec, length=length, unit=unit, s0=s0, owner=owner, n0=n0, n1=n1,
            first=first, last=last, offsets=offsets, total=total, global_s0=base[owner] + s0, base=base,
            tree=cKDTree(start + 0.5 * vec), half_max=float(length.max(initial=0.0)) / 2.0,
        )

    # --- candidate search -------------------------------------------------------------------

    def near(self, xy: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """(point index, segment index) rows for every segment whose midpoint is within radius."""
        hits = self.tree.query_ball_point(xy, radius + self.half_max, return_sorted=False)
        counts = np.fromiter(map(len, hits), dtype=np.intp, count=len(hits))
        seg = np.fromiter(itertools.chain.from_iterable(hits), dtype=np.intp, count=int(counts.sum()))
        return np.repeat(np.arange(len(hits)), counts), seg

    def knn(self, xy: np.ndarray, k: int, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The k nearest segments (by midpoint, within radius + half_max) of each point, dense.

        Returns seg [N,k] (padded with 0), found [N,k], and per point the distance within which no
        segment can have been missed: segments not returned lie further than this from the point.
        """
        k = min(k, len(self.length))
        reach = radius + self.half_max
        dist, idx = self.tree.query(xy, k=k, distance_upper_bound=reach)
        dist, idx = dist.reshape(len(xy), k), idx.reshape(len(xy), k)
        found = idx < len(self.length)
        safe = np.where(found[:, -1], dist[:, -1], reach) - self.half_max
        return np.where(found, idx, 0), found, safe

    def all_of(self, owners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row index into owners, segment index) for all segments of each given polyline."""
        lo, hi = self.offsets[owners], self.offsets[owners + 1]
        counts = hi - lo
        seg = np.repeat(lo, counts) + np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
        return np.repeat(np.arange(len(owners)), counts), seg

    # --- exact geometry per row -------------------------------------------------------------

    @cached_property
    def packed(self) -> np.ndarray:
        """Per-segment columns in one array, so a query gathers once instead of once per field."""
        cols = np.zeros((len(self.length), _NCOLS))
        cols[:, _SX], cols[:, _SY] = self.start[:, 0], self.start[:, 1]
        cols[:, _VX], cols[:, _VY] = self.vec[:, 0], self.vec[:, 1]
        cols[:, _UX], cols[:, _UY] = self.unit[:, 0], self.unit[:, 1]
        cols[:, _L] = self.length
        cols[:, _INV_L2] = 1.0 / np.maximum(self.length**2, EPS)
        cols[:, _INV_L] = 1.0 / np.maximum(self.length, EPS)
        cols[:, _S0] = self.s0
        cols[:, _N0X], cols[:, _N0Y] = self.n0[:, 0], self.n0[:, 1]
        cols[:, _DNX], cols[:, _DNY] = self.n1[:, 0] - self.n0[:, 0], self.n1[:, 1] - self.n0[:, 1]
        cols[:, _FIRST], cols[:, _LAST] = self.first, self.last
        return cols

    def distance(self, p: np.ndarray, seg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Euclidean distance of points p [M,2] to segments seg [M], and the unclipped foot fraction."""
        g = self.packed[seg]
        qx, qy = p[:, 0] - g[:, _SX], p[:, 1] - g[:, _SY]
        vx, vy = g[:, _VX], g[:, _VY]
        t = (qx * vx + qy * vy) * g[:, _INV_L2]
        tc = np.minimum(np.maximum(t, 0.0), 1.0)
        return np.hypot(qx - tc * vx, qy - tc * vy), t

    def frame(self, p: np.ndarray, seg: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Invert the interpolated-normal frame per row: (s, d, valid).

        Inside a segment solve p = a + t v + d n(t)/|n(t)|, n(t) = n0 + t (n1 - n0) (a quadratic
        in t); before the first / after the last segment the frame extends straight.
        """
        g = self.packed[seg]
        qx, qy = p[:, 0] - g[:, _SX], p[:, 1] - g[:, _SY]
        vx, vy, n0x, n0y, dnx, dny = g[:, _VX], g[:, _VY], g[:, _N0X], g[:, _N0Y], g[:, _DNX], g[:, _DNY]
        qa = dnx * vy - dny * vx  # -cross(v, dn)
        qb = (qx * dny - qy * dnx) - (vx * n0y - vy * n0x)
        qc = qx * n0y - qy * n0x
        disc = qb * qb - 4.0 * qa * qc
        den = qb + np.copysign(np.sqrt(np.maximum(disc, 0.0)), qb)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -2.0 * qc / den
        t_lin = (qx * g[:, _UX] + qy * g[:, _UY]) * g[:, _INV_L]
        straight = ((g[:, _FIRST] > 0) & (t_lin < 0.0)) | ((g[:, _LAST] > 0) & (t_lin > 1.0)) | (g[:, _L] <= EPS)
        t = np.where(straight, np.where(g[:, _L] <= EPS, 0.0, t_lin), t)
        valid = straight | ((disc >= 0.0) & (t >= -1e-9) & (t <= 1.0 + 1e-9))
        t = np.where(valid, t, 0.0)
        tc = np.minimum(np.maximum(t, 0.0), 1.0)
        nx, ny = n0x + tc * dnx, n0y + tc * dny
        d = ((qx - t * vx) * nx + (qy - t * vy) * ny) / np.maximum(np.hypot(nx, ny), EPS)
        return g[:, _S0] + t * g[:, _L], d, valid

    def point(self, owner: np.ndarray, s: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) [N,2] and heading [N] at arc length s and left offset d on polylines owner."""
        seg = np.searchsorted(self.global_s0, self.base[owner] + s, side="right") - 1
        seg = np.minimum(np.maximum(seg, self.offsets[owner]), self.offsets[owner + 1] - 1)
        g = self.packed[seg]
        ds = s - g[:, _S0]
        tc = np.minimum(np.maximum(ds * g[:, _INV_L], 0.0), 1.0) * (g[:, _L] > EPS)
        nx, ny = g[:, _N0X] + tc * g[:, _DNX], g[:, _N0Y] + tc * g[:, _DNY]
        norm = np.hypot(nx, ny)
        nx, ny = nx / norm, ny / norm
        xy = np.empty((len(seg), 2))
        xy[:, 0] = g[:, _SX] + ds * g[:, _UX] + d * nx
        xy[:, 1] = g[:, _SY] + ds * g[:, _UY] + d * ny
        return xy, np.arctan2(-nx, ny)


def best_per_point(pt: np.ndarray, key: np.ndarray, n: int) -> np.ndarray:
    """Row with the smallest finite key for each of n points, -1 if none; rows sorted by pt."""
    out = np.full(n, -1, dtype=np.intp)
    if pt.size == 0:
        return out
    counts = np.bincount(pt, minlength=n)
    has = counts > 0
    starts = (np.cumsum(counts) - counts)[has]
    mins = np.minimum.reduceat(key, starts)
    hit = np.flatnonzero(key == np.repeat(mins, counts[has]))
    first = hit[np.r_[True, pt[hit][1:] != pt[hit][:-1]]]
    ok = np.isfinite(key[first])
    out[pt[first][ok]] = first[ok]
    return out
