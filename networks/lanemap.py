"""LaneMap: the project's one reader of lane geometry, as flat numpy arrays.

The net is read once with sumolib and flattened; every query takes N points at once. Frenet
coordinates use the lane centreline's arc length ``s`` (geometric, which can differ slightly from
SUMO's lane position: SUMO gives all lanes of an edge one averaged length, see ``sumo_length``) and
a lateral offset ``d`` positive to the left of the direction of travel.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon

from networks.errors import UserError
from networks.files import CORRUPT, file_error
from networks.lanewalk import walk
from networks.permissions import EGO_VCLASS, check_vclass, describe, normalise
from networks.segment_table import SegmentTable, best_per_point
from networks.signals import SignalLinks

SEGMENT_MAX = 4.0  # m; longer centreline segments are split so midpoint search stays local
BOUNDARY_SEGMENT_MAX = 2.0  # m, for the drivable-area boundary
_NEAR_RADIUS = 5.0  # m; fast-path search radius: points further from their lane take the slow path
_KNN = 16  # nearest segment midpoints looked at on the fast path
_HEADING_PENALTY = 1e4  # ranks lanes facing the wrong way behind every lane facing the right way
_OUTSIDE_PENALTY = 1e3  # ranks lanes the point is not inside (or internal ones) behind normal lanes containing it
_PREFER_GAP = 1e2  # with `prefer`: ranks a normal lane containing the point behind a preferred lane the point lies on
_NEIGHBOURS = np.array([-1, 0, 1])
_CACHE: dict[tuple[str, int, str], LaneMap] = {}
_CACHE_SIZE = 8


@dataclass(frozen=True, eq=False)
class _Near:
    """Dense nearest-segment candidates of N points: [N,k] segments, mask, distances, foot fractions."""

    seg: np.ndarray
    found: np.ndarray
    safe: np.ndarray  # [N] no segment missed within this distance
    dist: np.ndarray
    t: np.ndarray


def _polygons(geom) -> list[Polygon]:
    """The polygonal parts of a geometry (make_valid and unions may add stray lines and points)."""
    return [g for g in shapely.get_parts(geom) if g.geom_type == "Polygon" and g.area > 0.0]


def _map_drivable_area(net_path: Path | None) -> list[Polygon]:
    """The map's own drivable area where a converter left one beside the net (nuPlan maps:
    ``OUT.drivable.poly.xml``): road segments, intersections, car parks are wider than SUMO's lanes."""
    if net_path is None:
        return []
    from networks.nuplan.drivable import drivable_path, read_drivable  # noqa: PLC0415 - only for converted maps

    area = read_drivable(drivable_path(Path(net_path)))
    return [] if area is None else _polygons(area)


@dataclass(frozen=True, eq=False)
class OtherLanes:
    """The lanes the LaneMap's vClass may not drive (cycleways, footpaths, rail, bus-only lanes): kept for
    queries and drawing, never in the LaneMap's own arrays, so no route, match or polygon uses them."""

    lane_ids: list[str]
    edge_ids: list[str]  # [K] the edge of each lane
    classes: list[frozenset[str]]  # [K] the vehicle classes each lane admits
    width: np.ndarray  # [K]
    centerlines: list[np.ndarray] = field(repr=False)

    def __len__(self) -> int:
        return len(self.lane_ids)

    def allowed(self, lane_id: str) -> str:
        """The classes a lane admits, as text ('bicycle', 'pedestrian', 'rail ...', 'none')."""
        return describe(self.classes[self.lane_ids.index(lane_id)])


def _root_attrs(path: Path) -> dict[str, str]:
    """Attributes of the net's root element (lefthand, version) without reading the rest."""
    import gzip  # noqa: PLC0415
    import xml.etree.ElementTree as ET  # noqa: PLC0415

    opener = gzip.open if path.name.endswith(".gz") else open
    try:
        with opener(path, "rb") as fh:
            _event, root = next(ET.iterparse(fh, events=("start",)))
    except (*CORRUPT, StopIteration):
        return {}
    return dict(root.attrib)


def _drivable(lanes: list, vclass: str) -> list[bool]:
    """Which lanes admit vclass; junction-internal lanes too, except chains that lead only to lanes it may
    not drive (their connection permissions can be wider than the lane they reach)."""
    memo: dict[int, frozenset[str]] = {}

    def classes(lane) -> frozenset[str]:
        perm = lane.getPermissions()
        key = id(perm)
        if key not in memo:
            memo[key] = normalise(perm)
        return memo[key]

    ok = {lane.getID(): vclass in classes(lane) for lane in lanes}
    internal_out: dict[str, list[str]] = {}
    for lane in lanes:
        lid = lane.getID()
        if ok[lid] and lid.startswith(":"):
            internal_out[lid] = [c.getViaLaneID() or c.getToLane().getID() for c in lane.getOutgoing()]
    changed = True
    while changed:  # drop internal lanes whose every successor was dropped (fixed point, short chains)
        changed = False
        for lid, outs in internal_out.items():
            if ok[lid] and outs and not any(ok.get(t, False) for t in outs):
                ok[lid], changed = False, True
    return [ok[lane.getID()] for lane in lanes]


def _signal_links(rows: list[tuple[int, int, str, int]]) -> SignalLinks:
    if not rows:
        return SignalLinks.empty()
    via, approach, tls, link = zip(*sorted(rows))
    return SignalLinks(np.array(via, dtype=np.intp), np.array(approach, dtype=np.intp), tuple(tls),
                       np.array(link, dtype=np.intp))


def _as_points(xy: np.ndarray) -> np.ndarray:
    return np.asarray(xy, dtype=float).reshape(-1, 2)


@dataclass(eq=False)
class LaneMap:
    """All lanes of a SUMO net (normal and junction-internal) as arrays indexed by lane number."""

    net_path: Path | None
    lane_ids: list[str]
    edge_ids: list[str]
    edge_of: np.ndarray  # [L] int, index into edge_ids
    is_internal: np.ndarray  # [L] bool
    lane_index: np.ndarray  # [L] int, SUMO index within its edge, 0 = rightmost
    width: np.ndarray  # [L]
    speed_limit: np.ndarray  # [L] m/s
    length: np.ndarray  # [L] centreline polyline length (m)
    sumo_length: np.ndarray  # [L] SUMO's lane length (lane positions are in these units)
    left: np.ndarray  # [L] int, neighbour lane on the same edge to the left (geometric, also when lefthand) or -1
    right: np.ndarray  # [L] to the right
    successors: list[np.ndarray]
    predecessors: list[np.ndarray]
    junction_shapes: list[np.ndarray]
    _centerlines: list[np.ndarray] = field(repr=False)
    _seg: SegmentTable = field(repr=False)
    vclass: str = EGO_VCLASS  # the vehicle class whose lanes these are
    edge_types: list[str] = field(default_factory=list)  # [E] SUMO edge type ('' where none; OSM: highway.*)
    lefthand: bool = False  # left-hand traffic (the net's root says lefthand="true")
    other_lanes: OtherLanes | None = None  # lanes vclass may not drive
    signals: SignalLinks = field(default_factory=SignalLinks.empty)  # signalised connections (via lanes)
    index: dict[str, int] = field(init=False, repr=False)
    edge_index: dict[str, int] = field(init=False, repr=False)
    heading_start: np.ndarray = field(init=False, repr=False)  # [L] lane direction at s = 0
    heading_end: np.ndarray = field(init=False, repr=False)  # [L] at s = length

    def __post_init__(self) -> None:
        self.index = {lid: i for i, lid in enumerate(self.lane_ids)}
        self.edge_index = {eid: i for i, eid in enumerate(self.edge_ids)}
        every, zero = np.arange(self.n_lanes), np.zeros(self.n_lanes)
        self.heading_start = self._seg.point(every, zero, zero)[1]
        self.heading_end = self._seg.point(every, self.length, zero)[1]

    def __repr__(self) -> str:
        others = len(self.other_lanes) if self.other_lanes is not None else 0
        return (f"LaneMap({self.net_path}, {self.n_lanes} {self.vclass} lanes, {int(self.is_internal.sum())} internal, "
                f"{others} others)")

    # --- construction -----------------------------------------------------------------------

    @classmethod
    def from_net(cls, path: str | Path, vclass: str = EGO_VCLASS) -> LaneMap:
        """Load a .net.xml once per (path, mtime, vclass) in this process: only the lanes `vclass` may drive
        become the map's lanes (the rest go to `other_lanes`)."""
        path = Path(path).expanduser().resolve()
        try:
            key = (str(path), path.stat().st_mtime_ns, check_vclass(vclass))
        except OSError as exc:
            raise UserError(f"network file not found: {path}") from exc
        if key not in _CACHE:
            if len(_CACHE) >= _CACHE_SIZE:
                _CACHE.pop(next(iter(_CACHE)))
            _CACHE[key] = cls._read(path, vclass)
        return _CACHE[key]

    @classmethod
    def _read(cls, path: Path, vclass: str = EGO_VCLASS) -> LaneMap:
        import sumolib  # noqa: PLC0415 - heavy import, only needed when reading

        try:  # sumolib parses with lxml where it is installed, else with xml.sax: CORRUPT holds both's errors
            net = sumolib.net.readNet(str(path), withInternal=True)
        except CORRUPT as exc:
            from networks.cache import entry_hint  # noqa: PLC0415

            raise file_error(path, "SUMO network", exc, entry_hint(path)) from None
        every = [lane for edge in net.getEdges(withInternal=True) for lane in edge.getLanes()]
        if not every:
            raise UserError(f"SUMO network {path} has no lanes")
        keep = _drivable(every, vclass)
        lanes = [lane for lane, k in zip(every, keep) if k]
        dropped = [lane for lane, k in zip(every, keep) if not k]
        if not any(not lane.getID().startswith(":") for lane in lanes):
            seen = sorted({describe(normalise(lane.getPermissions())) for lane in dropped})[:4]
            raise UserError(f"SUMO network {path} has no road a {vclass} may drive ({len(every)} lanes, for: "
                            f"{'; '.join(seen)})")
        kept_edges = {lane.getEdge().getID() for lane in lanes}
        edges = [e for e in net.getEdges(withInternal=True) if e.getID() in kept_edges]
        edge_ids = [e.getID() for e in edges]
        edge_pos = {e: i for i, e in enumerate(edge_ids)}
        lane_ids = [lane.getID() for lane in lanes]
        lane_pos = {lid: i for i, lid in enumerate(lane_ids)}
        n = len(lanes)
        edge_of = np.array([edge_pos[lane.getEdge().getID()] for lane in lanes], dtype=np.intp)
        lane_index = np.array([lane.getIndex() for lane in lanes], dtype=np.intp)
        # neighbours: same edge, index +-1
        by_edge_index = {(int(e), int(k)): i for i, (e, k) in enumerate(zip(edge_of, lane_index))}
        left = np.array([by_edge_index.get((int(e), int(k) + 1), -1) for e, k in zip(edge_of, lane_index)])
        right = np.array([by_edge_index.get((int(e), int(k) - 1), -1) for e, k in zip(edge_of, lane_index)])
        lefthand = _root_attrs(path).get("lefthand", "false").lower() in ("true", "1")
        if lefthand:  # SUMO's lane 0 is at the kerb, on the left: index + 1 lies to the right
            left, right = right, left
        succ: list[set[int]] = [set() for _ in range(n)]
        signal_rows: list[tuple[int, int, str, int]] = []
        for i, lane in enumerate(lanes):
            for conn in lane.getOutgoing():
                via = conn.getViaLaneID()
                target = via if via else conn.getToLane().getID()
                if target in lane_pos:
                    succ[i].add(lane_pos[target])
                    if via and conn.getTLSID() and conn.getTLLinkIndex() >= 0:
                        signal_rows.append((lane_pos[via], i, conn.getTLSID(), int(conn.getTLLinkIndex())))
        pred: list[list[int]] = [[] for _ in range(n)]
        for i, targets in enumerate(succ):
            for j in targets:
                pred[j].append(i)
        centerlines = [np.asarray(lane.getShape(), dtype=float)[:, :2] for lane in lanes]
        seg = SegmentTable.build(centerlines, SEGMENT_MAX)
        junctions = []
        for node in net.getNodes():
            if not any(e.getID() in kept_edges for e in node.getIncoming() + node.getOutgoing()):
                continue  # a junction of cycleways, footpaths or rail only
            shape = node.getShape()
            if shape is not None and len(shape) >= 3:
                junctions.append(np.asarray(shape, dtype=float)[:, :2])
        return cls(
            net_path=path,
            lane_ids=lane_ids,
            edge_ids=edge_ids,
            edge_of=edge_of,
            is_internal=np.array([lid.startswith(":") for lid in lane_ids]),
            lane_index=lane_index,
            width=np.array([lane.getWidth() for lane in lanes], dtype=float),
            speed_limit=np.array([lane.getSpeed() for lane in lanes], dtype=float),
            length=seg.total.copy(),
            sumo_length=np.array([lane.getLength() for lane in lanes], dtype=float),
            left=left.astype(np.intp),
            right=right.astype(np.intp),
            successors=[np.array(sorted(s), dtype=np.intp) for s in succ],
            predecessors=[np.array(sorted(p), dtype=np.intp) for p in pred],
            junction_shapes=junctions,
            _centerlines=centerlines,
            _seg=seg,
            vclass=vclass,
            edge_types=[e.getType() or "" for e in edges],
            lefthand=lefthand,
            other_lanes=OtherLanes(
                lane_ids=[lane.getID() for lane in dropped],
                edge_ids=[lane.getEdge().getID() for lane in dropped],
                classes=[normalise(lane.getPermissions()) for lane in dropped],
                width=np.array([lane.getWidth() for lane in dropped], dtype=float),
                centerlines=[np.asarray(lane.getShape(), dtype=float)[:, :2] for lane in dropped],
            ),
            signals=_signal_links(signal_rows),
        )

    # --- per-lane accessors -----------------------------------------------------------------

    @property
    def n_lanes(self) -> int:
        return len(self.lane_ids)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of all lane centrelines."""
        pts = np.concatenate(self._centerlines)
        return (float(pts[:, 0].min()), float(pts[:, 1].min()), float(pts[:, 0].max()), float(pts[:, 1].max()))

    def centerline(self, i: int) -> np.ndarray:
        """Centreline points [P,2] of lane i, in travel direction."""
        return self._centerlines[i]

    def lanes_of(self, edge_id: str) -> np.ndarray:
        """Lane indices of an edge ordered by SUMO lane index (rightmost first)."""
        lanes = np.flatnonzero(self.edge_of == self.edge_index[edge_id])
        return lanes[np.argsort(self.lane_index[lanes])]

    def polygon(self, i: int) -> Polygon:
        """Lane area: centreline buffered by width/2 with flat caps."""
        line = self._centerlines[i]
        if self.length[i] <= 1e-6:
            return Polygon()
        return LineString(line).buffer(self.width[i] / 2.0, cap_style="flat")

    @cached_property
    def drivable_area(self):
        """Union of every lane polygon and junction shape, and of the map's drivable area where one lies
        beside the net (a shapely (Multi)Polygon)."""
        ok = self.length > 1e-6
        lines = [LineString(self._centerlines[i]) for i in np.flatnonzero(ok)]
        polys = list(shapely.buffer(np.array(lines, dtype=object), self.width[ok] / 2.0, cap_style="flat"))
        for shape in self.junction_shapes:
            polys.extend(_polygons(shapely.make_valid(Polygon(shape))))
        polys.extend(_map_drivable_area(self.net_path))
        area = shapely.union_all(_polygons(shapely.union_all(polys)))
        shapely.prepare(area)
        return area

    @cached_property
    def _boundary(self) -> SegmentTable:
        parts = shapely.get_parts(shapely.boundary(self.drivable_area))
        rings = [np.asarray(r.coords)[:, :2] for r in parts if len(r.coords) >= 2]
        return SegmentTable.build(rings, BOUNDARY_SEGMENT_MAX)

    # --- vectorised queries -----------------------------------------------------------------

    def match(self, xy: np.ndarray, heading: np.ndarray | None = None, max_dist: float = 10.0,
              prefer: np.ndarray | None = None) -> np.ndarray:
        """Nearest lane per point, -1 if none within max_dist.

        Ranking: lanes facing within 90 deg of ``heading`` (when given) first, then lanes of ``prefer`` (lane
        indices) that the point lies on, then normal lanes that contain the point, then distance to the
        centreline. `prefer` is for a vehicle's route: where a junction's internal lanes overlap (a straight run
        and a turn start at the same stop line) the point lies on both, and only the route tells them apart.
        """
        mask = None
        if prefer is not None and len(prefer):
            mask = np.zeros(self.n_lanes, bool)
            mask[np.asarray(prefer, dtype=np.intp)] = True
        return self._match(_as_points(xy), heading, max_dist, mask)[0]

    def match_keeping(self, xy: np.ndarray, heading: float, keep: tuple[int, ...] = ()) -> int:
        """The lane of one pose (-1: none), keeping one of `keep` - the lane path a vehicle has followed so far -
        while the pose lies on it facing its way (the furthest along of them: the pose has reached it); else
        `match`. Inside a junction the internal lanes of a straight run and of a turn overlap, and matching
        afresh each plan flipped a vehicle's path between the two (it steered between them and left the lanes)."""
        p = _as_points(xy)[:1]
        if keep:
            cand = np.asarray(keep, dtype=np.intp)
            pts = np.repeat(p, len(cand), axis=0)
            s = np.clip(self.frenet(pts, cand)[0], 0.0, self.length[cand])
            facing = np.cos(self.heading_at(cand, s) - heading) > 0.0
            kept = np.flatnonzero(self.contains(pts, cand) & facing)
            if len(kept):
                return int(cand[kept[-1]])
        return int(self.match(p, np.array([heading]))[0])

    def locate(
        self, xy: np.ndarray, heading: np.ndarray | None = None, max_dist: float = 10.0
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """match + frenet in one search: (lanes, s, d); s and d are NaN where the lane is -1."""
        p = _as_points(xy)
        lanes, rows = self._match(p, heading, max_dist)
        s, d = self._frenet(p, lanes, rows)
        return lanes, s, d

    def _match(self, p: np.ndarray, heading: np.ndarray | None, max_dist: float,
               prefer: np.ndarray | None = None) -> tuple[np.ndarray, _Near]:
        n = len(p)
        h = None if heading is None else np.broadcast_to(np.asarray(heading, dtype=float).reshape(-1), n)
        out = np.full(n, -1, dtype=np.intp)
        # fast path: a few nearby segments settle every point that lies inside a lane facing its way
        near = self._near(p, min(_NEAR_RADIUS, max_dist))
        k = near.seg.shape[1]
        pt = np.repeat(np.arange(n), k)
        lane, key = self._match_rows(h, pt, near.seg.ravel(), near.dist.ravel(), near.t.ravel(), prefer)
        key = np.where(near.found, key.reshape(n, k), np.inf)
        rows = np.arange(n)
        j = np.argmin(key, axis=1)
        done = (key[rows, j] < _OUTSIDE_PENALTY) & (near.dist[rows, j] <= near.safe)
        out[done] = lane.reshape(n, k)[rows[done], j[done]]
        rest = np.flatnonzero(~done)
        if rest.size:  # off-lane or wrong-way points: search the full radius
            pt, seg = self._seg.near(p[rest], max_dist)
            dist, t = self._seg.distance(p[rest][pt], seg)
            lane, key = self._match_rows(None if h is None else h[rest], pt, seg, dist, t, prefer)
            best = best_per_point(pt, np.where(dist <= max_dist, key, np.inf), rest.size)
            hit = best >= 0
            out[rest[hit]] = lane[best[hit]]
        return out, near

    def _near(self, p: np.ndarray, radius: float) -> _Near:
        seg, found, safe = self._seg.knn(p, _KNN, radius)
        k = seg.shape[1]
        dist, t = self._seg.distance(np.repeat(p, k, axis=0), seg.ravel())
        return _Near(seg, found, safe, dist.reshape(-1, k), t.reshape(-1, k))

    def _match_rows(
        self, h: np.ndarray | None, pt: np.ndarray, seg: np.ndarray, dist: np.ndarray, t: np.ndarray,
        prefer: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per (point, segment) row: lane and ranking key (see match); `prefer`: a per-lane mask."""
        lane = self._seg.owner[seg]
        g = self._seg_attrs[seg]
        beyond_ends = ((g[:, 0] > 0) & (t < 0.0)) | ((g[:, 1] > 0) & (t > 1.0))
        on_lane = (dist <= g[:, 3]) & ~beyond_ends
        inside_normal = (g[:, 2] > 0) & on_lane
        if prefer is None:
            key = dist + _OUTSIDE_PENALTY * ~inside_normal
        else:
            preferred = prefer[lane] & on_lane
            key = dist + _OUTSIDE_PENALTY * ~(inside_normal | preferred) + _PREFER_GAP * ~preferred
        if h is not None:
            hh = h[pt]
            facing = g[:, 4] * np.cos(hh) + g[:, 5] * np.sin(hh)
            key = key + _HEADING_PENALTY * (facing < 0.0)
        return lane, key

    @cached_property
    def _seg_attrs(self) -> np.ndarray:
        """Per segment, packed for one gather: first, last, normal-lane flag, half width, unit x, unit y."""
        sg = self._seg
        own = sg.owner
        return np.column_stack(
            [sg.first, sg.last, ~self.is_internal[own], self.width[own] / 2.0, sg.unit]
        ).astype(float)

    def frenet(self, xy: np.ndarray, lanes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(s, d) of each point relative to its lane; NaN where the lane is -1."""
        p = _as_points(xy)
        lanes = np.asarray(lanes, dtype=np.intp).reshape(-1)
        return self._frenet(p, lanes, self._near(p, _NEAR_RADIUS))

    def _frenet(self, p: np.ndarray, lanes: np.ndarray, near: _Near) -> tuple[np.ndarray, np.ndarray]:
        """Frenet on the lane's nearest nearby segment and its two neighbours; else the whole lane."""
        n = len(p)
        s_out, d_out = np.full(n, np.nan), np.full(n, np.nan)
        rows = np.arange(n)
        mine = near.found & (self._seg.owner[near.seg] == lanes[:, None])
        j = np.argmin(np.where(mine, near.dist, np.inf), axis=1)
        has = mine[rows, j]
        safe_lanes = np.maximum(lanes, 0)
        lo, hi = self._seg.offsets[safe_lanes], self._seg.offsets[safe_lanes + 1] - 1
        cand = np.clip(near.seg[rows, j][:, None] + _NEIGHBOURS, lo[:, None], hi[:, None])
        s, d, valid = self._seg.frame(np.repeat(p, 3, axis=0), cand.ravel())
        key = np.where(valid, np.abs(d), np.inf).reshape(n, 3)
        jj = np.argmin(key, axis=1)
        done = has & (key[rows, jj] <= near.safe)  # no closer piece of the lane can have been missed
        pick = rows * 3 + jj
        s_out[done], d_out[done] = s[pick[done]], d[pick[done]]
        todo = np.flatnonzero(~done & (lanes >= 0))
        if todo.size:
            s_out[todo], d_out[todo] = self._frenet_whole_lane(p[todo], lanes[todo])
        return s_out, d_out

    def _frenet_whole_lane(self, p: np.ndarray, lanes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Frenet against every segment of the lane: for points far from it."""
        row, seg = self._seg.all_of(lanes)
        s, d, valid = self._seg.frame(p[row], seg)
        best = best_per_point(row, np.where(valid, np.abs(d), np.inf), len(p))
        s_out, d_out = np.full(len(p), np.nan), np.full(len(p), np.nan)
        ok = best >= 0
        s_out[ok], d_out[ok] = s[best[ok]], d[best[ok]]
        if not ok.all():  # no frame covers the point (far on the inside of a bend): nearest piece
            rest = ~ok
            in_rest = rest[row]
            dist, t = self._seg.distance(p[row[in_rest]], seg[in_rest])
            near = best_per_point(row[in_rest], dist, len(p))
            idx = np.flatnonzero(rest)
            r = near[idx]
            sg = seg[in_rest][r]
            tc = np.clip(t[r], 0.0, 1.0)
            foot = self._seg.start[sg] + tc[:, None] * self._seg.vec[sg]
            normal = self._seg.n0[sg] + tc[:, None] * (self._seg.n1[sg] - self._seg.n0[sg])
            side = np.sign(np.einsum("ij,ij->i", p[idx] - foot, normal))
            s_out[idx], d_out[idx] = self._seg.s0[sg] + tc * self._seg.length[sg], side * dist[r]
        return s_out, d_out

    def to_xy(self, lanes: np.ndarray, s: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World (x, y) [N,2] and heading [N] at (s, d) on each lane (extrapolated straight past the ends)."""
        lanes = np.asarray(lanes, dtype=np.intp).reshape(-1)
        s = np.broadcast_to(np.asarray(s, dtype=float), lanes.shape)
        d = np.broadcast_to(np.asarray(d, dtype=float), lanes.shape)
        return self._seg.point(lanes, s, d)

    def heading_at(self, lanes: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Lane direction (rad, 0 = east, CCW) at arc length s; continuous along the lane."""
        lanes = np.asarray(lanes, dtype=np.intp).reshape(-1)
        return self.to_xy(lanes, s, np.zeros(lanes.shape))[1]

    def contains(self, xy: np.ndarray, lanes: np.ndarray) -> np.ndarray:
        """Whether each point lies on its lane: 0 <= s <= length and |d| <= width/2."""
        lanes = np.asarray(lanes, dtype=np.intp).reshape(-1)
        s, d = self.frenet(xy, lanes)
        safe = np.maximum(lanes, 0)
        ok = (s >= 0.0) & (s <= self.length[safe]) & (np.abs(d) <= self.width[safe] / 2.0)
        return ok & (lanes >= 0)

    def lanes_near(self, xy: np.ndarray, radius: float) -> np.ndarray:
        """Sorted lane indices with any centreline point within radius of one point xy [2]."""
        p = _as_points(xy)[:1]
        pt, seg = self._seg.near(p, radius)
        dist, _t = self._seg.distance(p[pt], seg)
        return np.unique(self._seg.owner[seg[dist <= radius]])

    def sample(self, lane: int, s0: float, s1: float, n: int) -> np.ndarray:
        """n points [n,2] evenly spaced in s along a lane's centreline (extrapolated past its ends)."""
        s = np.linspace(s0, s1, n)
        return self._seg.point(np.full(n, lane, dtype=np.intp), s, np.zeros(n))[0]

    def route_path(self, start_lane: int, min_length: float) -> list[int]:
        """Lanes from start_lane following successors (straightest, then same lane index) until
        their summed length (start_lane's included) reaches min_length or the network ends. Internal lanes
        are included."""
        return walk(self, start_lane, min_length, count_start=True)

    def continuation_cost(self, cur: int, nxt: int) -> float:
        """Turn angle from cur into nxt plus a small cost per lane-index change on the next normal lane."""
        turn = abs((self.heading_end[nxt] - self.heading_end[cur] + np.pi) % (2 * np.pi) - np.pi)
        exit_lane, hops = nxt, 0
        while self.is_internal[exit_lane] and self.successors[exit_lane].size and hops < 8:
            exit_lane, hops = int(self.successors[exit_lane][0]), hops + 1
        ref = cur
        if self.is_internal[cur] and self.predecessors[cur].size:
            ref = int(self.predecessors[cur][0])
        return float(turn) + 0.05 * abs(int(self.lane_index[exit_lane]) - int(self.lane_index[ref]))

    def signed_distance_to_road(self, xy: np.ndarray) -> np.ndarray:
        """Distance to the drivable-area boundary, positive inside the road, negative outside."""
        p = _as_points(xy)
        area = self.drivable_area
        bnd = self._boundary
        k = min(16, len(bnd.length))
        _dist, idx = bnd.tree.query(p, k=k)
        idx = np.asarray(idx).reshape(len(p), k)
        rows = np.repeat(np.arange(len(p)), k)
        dist, _t = bnd.distance(p[rows], idx.reshape(-1))
        dist = dist.reshape(len(p), k).min(axis=1)
        inside = shapely.contains_xy(area, p[:, 0], p[:, 1])
        return np.where(inside, dist, -dist)
