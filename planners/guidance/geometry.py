"""Lane centrelines near one scene as torch tensors, in the ego frame, for differentiable map queries.

Energies need distances to lane centrelines (lane change, keep-in-lane, drivable area). Precomputing the
few polylines near the scene once per plan and measuring distances with torch ops keeps the queries exact
along lanes, smooth and differentiable. LineTensors are put into the ego frame (origin = ego rear axle)
in float64 numpy first, which is the same maths as moving the samples into the world frame but keeps
float32 precision where the samples live.
"""
from __future__ import annotations

import weakref
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from networks.lanemap import LaneMap
from networks.lanewalk import walk
from sumo_bridge.frames import affine_into, points_into, points_out_of

EPS = 1e-9


@dataclass
class LineTensors:
    """L polylines of up to P points, padded by repeating the last point. Ego frame, metres."""

    points: torch.Tensor  # [L, P, 2]
    seg_valid: torch.Tensor  # [L, P-1] bool
    half_width: torch.Tensor  # [L]
    # project()'s segment tables, built once per polyline set (an energy projects onto the same lanes at every
    # guided step of a plan); the tensors above are never changed in place
    _tables: dict = field(default_factory=dict, init=False, repr=False, compare=False)
    # the network lanes a lane path was chained from (SceneMap.path_of), () for any other polyline set
    lanes: tuple[int, ...] = field(default=(), repr=False, compare=False)

    @staticmethod
    def from_list(lines: list[np.ndarray], half_widths, dtype=torch.float32) -> "LineTensors":
        P = max(2, max(len(l) for l in lines))
        pts = np.zeros((len(lines), P, 2))
        valid = np.zeros((len(lines), P - 1), bool)
        for i, l in enumerate(lines):
            pts[i, : len(l)] = l
            pts[i, len(l):] = l[-1]
            valid[i, : len(l) - 1] = np.linalg.norm(np.diff(l, axis=0), axis=1) > 1e-6
        return LineTensors(torch.as_tensor(pts, dtype=dtype), torch.as_tensor(valid),
                         torch.as_tensor(np.asarray(half_widths, float), dtype=dtype))

    def to(self, dtype) -> "LineTensors":
        if self.points.dtype == dtype and self.half_width.dtype == dtype:
            return self
        return LineTensors(self.points.to(dtype), self.seg_valid, self.half_width.to(dtype))

    def segment_table(self, extend: bool) -> "SegmentTensors":
        if extend not in self._tables:
            self._tables[extend] = SegmentTensors.build(self, extend)
        return self._tables[extend]


@dataclass
class SegmentTensors:
    """Every segment of a polyline set: starts a and vectors u [L, S, 2], |u|^2, the clamp of the foot
    parameter (lo, hi: [0, 1], or unbounded at the ends with `extend`) and validity [L, S]; and the same in
    float64 numpy, flat, for the nearest-segment search."""

    a: torch.Tensor
    u: torch.Tensor
    seg_len2: torch.Tensor
    lo: torch.Tensor
    hi: torch.Tensor
    valid: torch.Tensor
    search: tuple[np.ndarray, ...]  # U^T, -2 A^T [2, L*S]; |u|^2, a.u, |a|^2 (inf: invalid), lo, hi [L*S]
    flat: tuple[np.ndarray, np.ndarray]  # A, U [L*S, 2] (float64)

    @staticmethod
    def build(lines: LineTensors, extend: bool) -> "SegmentTensors":
        a = lines.points[:, :-1]
        u = lines.points[:, 1:] - a
        seg_len2 = (u ** 2).sum(-1).clamp(min=EPS)
        lo = torch.zeros_like(seg_len2)
        hi = torch.ones_like(seg_len2)
        if extend:
            first = torch.zeros_like(lines.seg_valid)
            first[:, 0] = True
            last_idx = lines.seg_valid.long().cumsum(-1).argmax(-1)
            last = torch.zeros_like(lines.seg_valid)
            last[torch.arange(len(last_idx)), last_idx] = True
            lo = torch.where(first, torch.full_like(lo, -1e6), lo)
            hi = torch.where(last, torch.full_like(hi, 1e6), hi)
        A, U = a.numpy().astype(np.float64).reshape(-1, 2), u.numpy().astype(np.float64).reshape(-1, 2)
        aa = np.where(lines.seg_valid.numpy().reshape(-1), (A * A).sum(-1), np.inf)
        search = (np.ascontiguousarray(U.T), np.ascontiguousarray(-2.0 * A.T), np.maximum((U * U).sum(-1), EPS),
                  (A * U).sum(-1), aa, lo.numpy().astype(np.float64).reshape(-1),
                  hi.numpy().astype(np.float64).reshape(-1))
        return SegmentTensors(a, u, seg_len2, lo, hi, lines.seg_valid, search, (A, U))


CANDIDATES = 3  # segments per point and polyline measured exactly (project); the rest are ruled out first


def project(lines: LineTensors, xy: torch.Tensor, extend: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Unsigned distance [..., L] and signed lateral offset (> 0 left) [..., L] of points xy [..., 2].

    extend=True lets the first and last segment run on straight (the Frenet frame of a lane that is
    followed past the polyline's ends); otherwise the ends are round caps.

    The nearest segment is found in two passes: a search over every segment without autograd (float64, as
    products of points and segments: a few whole-table ops instead of a graph over [..., L, S, 2]), then the
    CANDIDATES nearest are measured as before and the nearest of them is kept. The values and gradients are
    those of measuring every segment (the same arithmetic on the segment chosen; ties go to the lower index).
    """
    tab = lines.segment_table(extend)
    a, u, seg_len2, lo, hi, valid = tab.a, tab.u, tab.seg_len2, tab.lo, tab.hi, tab.valid
    if a.shape[1] > CANDIDATES:  # measure only the candidates: [..., L, K] instead of [L, S]
        idx = _nearest_segments(tab, xy, CANDIDATES)
        lane = torch.arange(a.shape[0]).reshape(-1, 1)
        a, u, seg_len2, lo, hi, valid = (v[lane, idx] for v in (a, u, seg_len2, lo, hi, valid))
    rel = xy[..., None, None, :] - a  # [..., L, S, 2]
    t = (rel * u).sum(-1) / seg_len2
    tc = torch.maximum(torch.minimum(t, hi), lo)
    foot = a + tc[..., None] * u
    diff = rel - (foot - a)
    dist2 = (diff ** 2).sum(-1)
    dist2 = torch.where(valid, dist2, torch.full_like(dist2, 1e12))
    best = dist2.argmin(-1, keepdim=True)  # the nearest segment; min is differentiable where it is unique
    d2 = dist2.gather(-1, best)[..., 0]
    cross = (u[..., 0] * rel[..., 1] - u[..., 1] * rel[..., 0]) / seg_len2.sqrt()
    lat = cross.expand_as(dist2).gather(-1, best)[..., 0]
    return torch.sqrt(d2 + EPS), lat


def segment_distances(tab: SegmentTensors, p: np.ndarray) -> np.ndarray:
    """Squared distances [N, L, S] of points p [N, 2] (float64) to every segment (inf where invalid), without a
    graph and in a few whole-table ops: |p - a|^2 - 2 t (p - a).u + t^2 |u|^2, the dot products as matrix products
    (in place: at [80, 155] the allocations cost as much as the arithmetic)."""
    L, S = tab.valid.shape
    UT, A2T, uu, au, aa, lo, hi = tab.search
    pu = p @ UT  # (p - a).u  [N, L*S]
    pu -= au
    t = pu / uu
    np.minimum(t, hi, out=t)
    np.maximum(t, lo, out=t)
    d2 = p @ A2T  # -2 p.a
    d2 += aa  # |a|^2, inf where the segment is invalid
    d2 += (p * p).sum(-1)[:, None]
    pu *= t
    pu *= 2.0
    d2 -= pu
    t *= t
    t *= uu
    d2 += t
    return d2.reshape(-1, L, S)


def _nearest_segments(tab: SegmentTensors, xy: torch.Tensor, k: int) -> torch.Tensor:
    """Indices [..., L, k] (ascending) of the k segments nearest each point, per polyline."""
    d2 = segment_distances(tab, xy.detach().numpy().astype(np.float64).reshape(-1, 2))
    idx = np.sort(np.argpartition(d2, k - 1, axis=-1)[..., :k], axis=-1)
    return torch.from_numpy(idx.reshape(*xy.shape[:-1], tab.valid.shape[0], k))


NEAR_M = 25.0  # segments farther than this from every query point cannot be the nearest road edge or strip


def _segments(lines: LineTensors) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The valid segments of all polylines as one flat table: starts [N, 2], vectors [N, 2], owner [N]."""
    valid = lines.seg_valid
    owner = torch.arange(len(valid))[:, None].expand_as(valid)[valid]
    return lines.points[:, :-1][valid], (lines.points[:, 1:] - lines.points[:, :-1])[valid], owner


def _near_points(a: torch.Tensor, u: torch.Tensor, xy: torch.Tensor, margin: float) -> torch.Tensor:
    """Mask [N] of segments whose bounding box comes within `margin` of the points' bounding box
    (all of them when none does): a trajectory covers a small part of a 260 m scene window."""
    p = xy.detach().reshape(-1, 2)
    lo, hi = p.min(0).values - margin, p.max(0).values + margin
    keep = ((torch.maximum(a, a + u) >= lo) & (torch.minimum(a, a + u) <= hi)).all(-1)
    return keep if keep.any() else torch.ones_like(keep)


def _segment_distance(a: torch.Tensor, u: torch.Tensor, xy: torch.Tensor) -> torch.Tensor:
    """Distance [..., N] of points [..., 2] to N segments (round caps)."""
    rel = xy[..., None, :] - a
    t = ((rel * u).sum(-1) / (u ** 2).sum(-1).clamp(min=EPS)).clamp(0.0, 1.0)
    return torch.sqrt(((rel - t[..., None] * u) ** 2).sum(-1) + EPS)


def signed_distance(lines: LineTensors, xy: torch.Tensor, edges: LineTensors | None = None) -> torch.Tensor:
    """Signed distance to the road, > 0 on it.

    With `edges` (the drivable area's boundary near the scene): sign from the lane strips, magnitude the
    distance to the nearest edge segment - exact, and a vehicle straddling two lanes is not "off-road".
    Without: max over lanes of (half width - distance to the centreline), exact within a single strip and
    a lower bound between adjacent lanes. Both work on flat segment tables, not on polylines padded to
    the longest one (a junction's boundary ring is hundreds of points long: padding cost 100x).
    """
    a, u, owner = _segments(lines)
    near = _near_points(a, u, xy, NEAR_M)
    a, u, owner = a[near], u[near], owner[near]
    strip = (lines.half_width[owner] - _segment_distance(a, u, xy)).max(-1).values
    if edges is None:
        return strip
    ea, eu, _ = _segments(edges)
    near = _near_points(ea, eu, xy, NEAR_M)
    d_edge = _segment_distance(ea[near], eu[near], xy).min(-1).values
    return torch.where(strip >= -1e-3, d_edge, -d_edge)  # on a shared lane boundary is inside


def road_edges(area, radius: float, spacing: float = 2.0, dtype=torch.float32, origin=None) -> LineTensors | None:
    """Boundary of a shapely (multi)polygon (ego frame when origin is given) inside a box of half-size radius,
    without the box's own sides (the road goes on past the window)."""
    import shapely
    import shapely.affinity
    from shapely.geometry import box

    if origin is not None:
        area = shapely.affinity.affine_transform(area, affine_into(origin))
    clipped = area.intersection(box(-radius, -radius, radius, radius))
    lines = []
    for ring in shapely.get_parts(shapely.boundary(clipped)):
        pts = _resample(np.asarray(ring.coords)[:, :2], spacing)
        on_box = (np.abs(np.abs(pts) - radius) < 1e-3).any(-1)
        keep = ~(on_box[:-1] & on_box[1:])
        start = 0
        for j in range(len(keep) + 1):  # split where a piece runs along the window
            if j == len(keep) or not keep[j]:
                if j - start >= 1:
                    lines.append(pts[start:j + 1])
                start = j + 1
    lines = [l for l in lines if len(l) >= 2]
    if not lines:
        return None
    return LineTensors.from_list(lines, np.zeros(len(lines)), dtype)


def _resample(line: np.ndarray, spacing: float) -> np.ndarray:
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] < 1e-6:
        return line[:1]
    n = max(2, int(np.ceil(s[-1] / spacing)) + 1)
    q = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(q, s, line[:, 0]), np.interp(q, s, line[:, 1])], -1)


def _clip_window(line: np.ndarray, radius: float) -> list[np.ndarray]:
    """Parts of a polyline inside a disc around the ego (plus one point either side, so they reach out)."""
    inside = np.linalg.norm(line, axis=1) <= radius
    if not inside.any():
        return []
    idx = np.flatnonzero(inside)
    lo, hi = max(idx[0] - 1, 0), min(idx[-1] + 2, len(line))
    return [line[lo:hi]]


@dataclass
class SceneMap:
    """All lane strips near the scene, and the ego's lane (extended along its successors) as one polyline."""

    lanes: LineTensors
    ego_lane: LineTensors  # one polyline: the ego lane centreline, ahead and behind
    # road boundary near the scene (exact signed distance), or a function that makes it: only the drivable-area
    # energy reads it, so a plan that has none does not clip the network's polygon (~1.3 ms a plan)
    edges_source: "LineTensors | None | Callable[[], LineTensors | None]" = None
    # (ego-frame xy, heading, prefer) -> the lane path through that pose, like ego_lane (None: on no lane); only
    # where the network is known (not from an observation's lane pieces). `prefer`: the lanes of the path it gave
    # last plan (LineTensors.lanes): a pose still on one of them keeps that path
    path_of: Callable[..., LineTensors | None] | None = field(default=None, repr=False)

    @property
    def edges(self) -> LineTensors | None:
        if callable(self.edges_source):
            self.edges_source = self.edges_source()
        return self.edges_source

    def signed_distance(self, xy: torch.Tensor) -> torch.Tensor:
        return signed_distance(self.lanes.to(xy.dtype), xy, None if self.edges is None else self.edges.to(xy.dtype))

    def lane_of(self, xy: np.ndarray, heading: float | None = None) -> LineTensors:
        """The lane strip nearest a point (facing within 90 deg of heading when given), as one polyline."""
        with torch.no_grad():
            dist, _ = project(self.lanes, torch.as_tensor(np.asarray(xy, float), dtype=self.lanes.points.dtype))
        d = dist.numpy().copy()
        if heading is not None:
            p = self.lanes.points.numpy()
            seg = np.diff(p, axis=1)
            rel = np.asarray(xy)[None, None] - p[:, :-1]
            j = np.argmin((rel ** 2).sum(-1) + np.where(self.lanes.seg_valid.numpy(), 0, 1e12), axis=1)
            u = seg[np.arange(len(p)), j]
            facing = u @ np.array([np.cos(heading), np.sin(heading)]) > 0
            d = np.where(facing, d, d + 1e6)
        i = int(np.argmin(d))
        return LineTensors(self.lanes.points[i:i + 1], self.lanes.seg_valid[i:i + 1], self.lanes.half_width[i:i + 1])


_RESAMPLED: "weakref.WeakKeyDictionary[LaneMap, dict]" = weakref.WeakKeyDictionary()


def resampled(lm: LaneMap, key, make) -> np.ndarray:
    """A world-frame polyline of the network resampled once (lane centrelines, ego-lane chains), then reused by
    every plan: a plan only moves it into its ego frame and clips it (the same numbers as resampling per plan)."""
    cache = _RESAMPLED.setdefault(lm, {})
    if key not in cache:
        cache[key] = make()
    return cache[key]


def scene_from_lanemap(lm: LaneMap, origin: np.ndarray, radius: float = 260.0, spacing: float = 2.0,
                       behind: float = 60.0, ahead: float = 250.0) -> SceneMap:
    """Lane polylines within radius of the ego from the SUMO network (internal lanes included: junctions)."""
    lanes = lm.lanes_near(origin[:2], radius)
    lines, hw = [], []
    for i in lanes:
        line = resampled(lm, ("lane", int(i), spacing), lambda: _resample(lm.centerline(int(i)), spacing))
        pts = points_into(line, origin)
        for part in _clip_window(pts, radius):
            if len(part) >= 2:
                lines.append(part)
                hw.append(0.5 * lm.width[int(i)])
    ego = int(lm.match(origin[:2][None], np.array([origin[2]]))[0])
    if ego < 0:
        ego = int(lanes[0]) if len(lanes) else 0
    window = max(radius, ahead)

    def edges() -> LineTensors | None:
        return road_edges(lm.drivable_area, window, spacing, origin=np.asarray(origin, float))

    def path_of(xy: np.ndarray, heading: float, prefer: tuple[int, ...] = ()) -> LineTensors | None:
        """The lane path through an ego-frame pose (None: on no lane), as the ego's is made; a pose still on one
        of the lanes `prefer` keeps it (LaneMap.match_keeping)."""
        world = points_out_of(np.asarray(xy, float)[None], origin)
        lane = lm.match_keeping(world, heading + origin[2], prefer)
        return None if lane < 0 else lane_path(lm, lane, origin, window, spacing, behind, ahead)

    return SceneMap(LineTensors.from_list(lines, hw), lane_path(lm, ego, origin, window, spacing, behind, ahead), edges,
                    path_of)


def lane_path(lm: LaneMap, lane: int, origin: np.ndarray, window: float, spacing: float = 2.0, behind: float = 60.0,
              ahead: float = 250.0) -> LineTensors:
    """One lane's centreline chained with its predecessors (`behind` m) and its straightest successors (`ahead`
    m), in the frame of origin, clipped to a disc of `window` m."""
    path = lm.route_path(lane, ahead)
    back = walk(lm, lane, behind, forward=False, straightest=False)[::-1]  # first predecessors, the lane last
    chain = back[:-1] + path
    line = resampled(lm, ("chain", tuple(int(i) for i in chain), spacing),
                     lambda: _resample(np.concatenate([lm.centerline(i) for i in chain]), spacing))
    pts = points_into(line, origin)
    parts = _clip_window(pts, window)
    out = LineTensors.from_list([parts[0] if parts else pts], [0.5 * lm.width[lane]])
    out.lanes = tuple(int(i) for i in chain)
    return out


def _chain(points: np.ndarray, start: int, tol: float = 0.5) -> list[int]:
    """Segments that join end to start, forward and backward from one segment (observation lane pieces)."""
    order = [start]
    used = {start}
    for direction in (1, -1):
        cur = start
        while True:
            end = points[cur, -1] if direction == 1 else points[cur, 0]
            other = points[:, 0] if direction == 1 else points[:, -1]
            gap = np.linalg.norm(other - end, axis=1)
            gap[list(used)] = np.inf
            j = int(np.argmin(gap))
            if gap[j] > tol:
                break
            used.add(j)
            order = order + [j] if direction == 1 else [j] + order
            cur = j
    return order


def scene_from_observation(lanes: np.ndarray, lane_mask: np.ndarray) -> SceneMap:
    """A SceneMap from an observation's lane features (ego frame: x, y, dir, left offset, right offset...).

    Held-out data samples carry no world pose, only these 20 m lane pieces; chaining the pieces that join
    end to start rebuilds the ego lane past the piece the ego stands on.
    """
    pts = np.asarray(lanes[lane_mask.astype(bool), :, :2], float)
    half = np.linalg.norm(np.asarray(lanes[lane_mask.astype(bool), :, 4:6], float), axis=-1).mean(-1)
    if len(pts) == 0:
        raise ValueError("the observation has no lanes")
    lines = LineTensors.from_list(list(pts), half)
    with torch.no_grad():
        dist, _ = project(lines, torch.zeros(2))
    seg = pts[:, -1] - pts[:, 0]
    facing = seg[:, 0] > 0
    d = np.where(facing, dist.numpy(), np.inf)
    ego = int(np.argmin(d)) if np.isfinite(d).any() else int(np.argmin(dist.numpy()))
    chain = _chain(pts, ego)
    line = np.concatenate([pts[chain[0]]] + [pts[j][1:] for j in chain[1:]])
    from shapely import union_all
    from shapely.geometry import LineString

    strips = union_all([LineString(p).buffer(h, cap_style="flat") for p, h in zip(pts, half)])
    return SceneMap(lines, LineTensors.from_list([line], [half[ego]]), road_edges(strips, 1000.0))
