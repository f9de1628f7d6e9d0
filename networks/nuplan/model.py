"""The validated, projected nuPlan map the converter works on, and how it is built from the raw layers.

Validation is strict by default: the first bad feature raises a UserError naming layer and fid. With
``lenient`` the bad feature (and whatever depends on it) is dropped and listed in ``skipped``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry import LineString

from networks.errors import UserError
from networks.nuplan.reader import NULL, RawMap
from networks.nuplan.schema import DRIVABLE_LAYERS

DEFAULT_SPEED = 13.41  # m/s (30 mph) for lanes whose group has no speed limit at all
DEFAULT_WIDTH = 3.5  # m where a lane's boundaries are unusable
MIN_WIDTH, MAX_WIDTH = 1.5, 10.0
MIN_LENGTH = 1e-3  # m; shorter baselines count as zero-length
WIDTH_SAMPLES = np.linspace(0.1, 0.9, 9)  # fractions along a baseline where the width is measured


@dataclass(frozen=True)
class Problem:
    """One bad feature: where it is and why it was rejected (or skipped, when lenient)."""

    layer: str
    fid: int
    reason: str

    def __str__(self) -> str:
        return f"layer {self.layer}, fid {self.fid}: {self.reason}"


@dataclass(eq=False)
class NuplanMap:
    """Lanes, connectors and areas in projected metres; arrays are aligned per lane / per connector."""

    source: str
    crs: str
    lane_fid: np.ndarray  # [L]
    lane_group: np.ndarray  # [L] lane group (roadblock) fid
    lane_index: np.ndarray  # [L] 0 = leftmost
    lane_speed: np.ndarray  # [L] m/s
    lane_width: np.ndarray  # [L] m
    lane_line: list[np.ndarray]  # [L] baseline points [P,2], travel direction
    conn_fid: np.ndarray  # [C]
    conn_exit: np.ndarray  # [C] upstream lane fid (the connector starts on it)
    conn_entry: np.ndarray  # [C] downstream lane fid
    conn_speed: np.ndarray  # [C]
    conn_stop_lines: list[tuple[str, ...]]  # [C] traffic-light stop line fids
    conn_intersection: np.ndarray  # [C] intersection fid or -1
    conn_line: list[np.ndarray]  # [C]
    intersections: dict[int, shapely.Geometry]
    drivable: list[shapely.Geometry]
    skipped: list[Problem] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def n_lanes(self) -> int:
        return len(self.lane_fid)

    @property
    def n_connectors(self) -> int:
        return len(self.conn_fid)

    def lane_pos(self) -> dict[int, int]:
        return {int(f): i for i, f in enumerate(self.lane_fid)}


class _Checker:
    """Raises on the first problem, or collects them when lenient."""

    def __init__(self, source: str, lenient: bool) -> None:
        self.source, self.lenient, self.problems = source, lenient, []

    def bad(self, layer: str, fid: int, reason: str) -> None:
        problem = Problem(layer, int(fid), reason)
        if not self.lenient:
            raise UserError(f"{self.source}: {problem}")
        self.problems.append(problem)


def _single_line(geom) -> LineString | None:
    """A (Multi)LineString as one LineString, or None if it is not one connected line."""
    if geom is None or shapely.is_empty(geom):
        return None
    if geom.geom_type == "LineString":
        return geom
    if geom.geom_type == "MultiLineString":
        merged = shapely.line_merge(geom)
        return merged if merged.geom_type == "LineString" else None
    return None


def _baselines(raw: RawMap, chk: _Checker) -> tuple[dict[int, np.ndarray], dict[int, np.ndarray]]:
    """Baseline points per lane fid and per connector fid; one each, of positive length."""
    bl = raw["baseline_paths"]
    lane_ref, conn_ref = bl.int_col("lane_fid"), bl.int_col("lane_connector_fid")
    lengths = shapely.length(bl.geom)
    lanes: dict[int, np.ndarray] = {}
    conns: dict[int, np.ndarray] = {}
    for fid, lf, cf, geom, length in zip(bl.fids, lane_ref, conn_ref, bl.geom, lengths):
        if (lf == NULL) == (cf == NULL):
            chk.bad("baseline_paths", fid, "needs exactly one of lane_fid and lane_connector_fid")
            continue
        line = _single_line(geom)
        if line is None:
            chk.bad("baseline_paths", fid, "geometry is not a single line")
            continue
        if not np.isfinite(length) or length < MIN_LENGTH:
            chk.bad("baseline_paths", fid, f"zero-length baseline (of {'lane' if lf != NULL else 'connector'} "
                                           f"{lf if lf != NULL else cf})")
            continue
        target, key = (lanes, int(lf)) if lf != NULL else (conns, int(cf))
        if key in target:
            chk.bad("baseline_paths", fid, f"second baseline for {'lane' if lf != NULL else 'connector'} {key}")
            continue
        pts = np.asarray(line.coords, dtype=float)[:, :2]
        keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6])
        target[key] = pts[keep]
    return lanes, conns


def _widths(raw: RawMap, lines: list[np.ndarray], left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Lane width = distance baseline -> left boundary + baseline -> right boundary, median of samples."""
    bnd = raw["boundaries"]
    pos = {int(f): i for i, f in enumerate(bnd.fids)}
    li = np.array([pos.get(int(f), -1) for f in left])
    ri = np.array([pos.get(int(f), -1) for f in right])
    width = np.full(len(lines), DEFAULT_WIDTH)
    ok = np.flatnonzero((li >= 0) & (ri >= 0))
    if ok.size == 0:
        return width
    k = len(WIDTH_SAMPLES)
    base = linestrings([lines[i] for i in ok])
    pts = shapely.line_interpolate_point(np.repeat(base, k), np.tile(WIDTH_SAMPLES, ok.size), normalized=True)
    dl = shapely.distance(pts, np.repeat(bnd.geom[li[ok]], k)).reshape(-1, k)
    dr = shapely.distance(pts, np.repeat(bnd.geom[ri[ok]], k)).reshape(-1, k)
    w = np.median(dl + dr, axis=1)
    width[ok] = np.where(np.isfinite(w) & (w >= MIN_WIDTH) & (w <= MAX_WIDTH), w, DEFAULT_WIDTH)
    return width


def linestrings(lines: list[np.ndarray]) -> np.ndarray:
    """Many polylines -> an array of LineStrings in one shapely call."""
    sizes = np.array([len(p) for p in lines], dtype=np.intp)
    return shapely.linestrings(np.concatenate(lines), indices=np.repeat(np.arange(len(lines)), sizes))


def _stop_lines(text: str) -> tuple[str, ...]:
    return tuple(p.strip() for p in str(text).split(",") if p.strip())


def build_map(raw: RawMap, lenient: bool = False) -> NuplanMap:
    """Validate the raw layers and align them per lane and per connector."""
    src = str(raw.path)
    chk = _Checker(src, lenient)
    lane_lines, conn_lines = _baselines(raw, chk)
    groups = {int(f) for f in raw["lane_groups_polygons"].fids}
    boundaries = {int(f) for f in raw["boundaries"].fids}
    lp = raw["lanes_polygons"]
    group_col, index_col = lp.int_col("lane_group_fid"), lp.int_col("lane_index")
    left_col, right_col = lp.int_col("left_boundary_fid"), lp.int_col("right_boundary_fid")
    speed_col = lp.float_col("speed_limit_mps")
    lane_fid_col = lp.int_col("lane_fid")
    keep: list[int] = []
    seen_index: dict[tuple[int, int], int] = {}
    for row, fid in enumerate(lp.fids):
        fid = int(fid)
        if lane_fid_col[row] != NULL and lane_fid_col[row] != fid:
            chk.bad("lanes_polygons", fid, f"lane_fid {lane_fid_col[row]} differs from fid")
            continue
        if group_col[row] not in groups:
            chk.bad("lanes_polygons", fid, f"dangling lane_group_fid {group_col[row]}")
            continue
        if index_col[row] == NULL:
            chk.bad("lanes_polygons", fid, "lane_index is null")
            continue
        for name, col in (("left_boundary_fid", left_col), ("right_boundary_fid", right_col)):
            if col[row] not in boundaries:
                chk.bad("lanes_polygons", fid, f"dangling {name} {col[row]}")
                break
        else:
            if fid not in lane_lines:
                chk.bad("lanes_polygons", fid, "lane has no baseline path")
                continue
            slot = (int(group_col[row]), int(index_col[row]))
            if slot in seen_index:
                chk.bad("lanes_polygons", fid, f"lane_index {slot[1]} used twice in lane group {slot[0]}")
                continue
            seen_index[slot] = fid
            keep.append(row)
    rows = np.array(keep, dtype=np.intp)
    lane_fid = lp.fids[rows].astype(np.int64)
    lane_set = {int(f) for f in lane_fid}
    for fid in sorted(set(lane_lines) - lane_set - {int(f) for f in lp.fids}):
        chk.bad("baseline_paths", fid, f"baseline of lane {fid}, which is not in lanes_polygons")
    lines = [lane_lines[int(f)] for f in lane_fid]
    lane_group = group_col[rows]
    speed = speed_col[rows]
    notes: list[str] = []
    speed = _fill_lane_speeds(speed, lane_group, notes)
    width = _widths(raw, lines, left_col[rows], right_col[rows])

    lc = raw["lane_connectors"]
    exit_col, entry_col = lc.int_col("exit_lane_fid"), lc.int_col("entry_lane_fid")
    inter_col = lc.int_col("intersection_fid")
    cspeed_col = lc.float_col("speed_limit_mps")
    stop_col = lc.str_col("traffic_light_stop_line_fids")
    inter_geoms = {int(f): g for f, g in zip(raw["intersections"].fids, raw["intersections"].geom)}
    stops = {str(int(f)) for f in raw["stop_polygons"].fids}
    lane_speed = dict(zip(lane_fid.tolist(), speed.tolist()))
    ckeep: list[int] = []
    pairs: dict[tuple[int, int], int] = {}
    for row, fid in enumerate(lc.fids):
        fid = int(fid)
        ex, en = int(exit_col[row]), int(entry_col[row])
        if ex not in lane_set:
            chk.bad("lane_connectors", fid, f"dangling exit_lane_fid {ex}" + _why_missing(ex, lp.fids))
            continue
        if en not in lane_set:
            chk.bad("lane_connectors", fid, f"dangling entry_lane_fid {en}" + _why_missing(en, lp.fids))
            continue
        if fid not in conn_lines:
            chk.bad("lane_connectors", fid, "connector has no baseline path")
            continue
        if inter_col[row] != NULL and int(inter_col[row]) not in inter_geoms:
            chk.bad("lane_connectors", fid, f"dangling intersection_fid {inter_col[row]}")
            continue
        bad_stop = [s for s in _stop_lines(stop_col[row]) if s not in stops]
        if bad_stop:
            chk.bad("lane_connectors", fid, f"dangling traffic_light_stop_line_fids {','.join(bad_stop)}")
            continue
        if (ex, en) in pairs:
            chk.bad("lane_connectors", fid, f"second connector from lane {ex} to lane {en} (first: {pairs[ex, en]})")
            continue
        pairs[ex, en] = fid
        ckeep.append(row)
    crow = np.array(ckeep, dtype=np.intp)
    conn_fid = lc.fids[crow].astype(np.int64)
    conn_set = {int(f) for f in lc.fids}
    for fid in sorted(set(conn_lines) - conn_set):
        chk.bad("baseline_paths", fid, f"baseline of connector {fid}, which is not in lane_connectors")
    conn_exit, conn_entry = exit_col[crow], entry_col[crow]
    cspeed = cspeed_col[crow]
    fill = np.array([max(lane_speed[int(a)], lane_speed[int(b)]) for a, b in zip(conn_exit, conn_entry)])
    cspeed = np.where(np.isfinite(cspeed) & (cspeed > 0), cspeed, fill if len(fill) else cspeed)
    drivable = []
    for name in DRIVABLE_LAYERS:
        geoms = raw[name].geom
        drivable.extend(g for g in geoms if g is not None and not shapely.is_empty(g))
    return NuplanMap(
        source=src,
        crs=raw.crs,
        lane_fid=lane_fid,
        lane_group=lane_group.astype(np.int64),
        lane_index=index_col[rows].astype(np.int64),
        lane_speed=speed,
        lane_width=width,
        lane_line=lines,
        conn_fid=conn_fid,
        conn_exit=conn_exit.astype(np.int64),
        conn_entry=conn_entry.astype(np.int64),
        conn_speed=cspeed.astype(float),
        conn_stop_lines=[_stop_lines(stop_col[r]) for r in crow],
        conn_intersection=inter_col[crow].astype(np.int64),
        conn_line=[conn_lines[int(f)] for f in conn_fid],
        intersections=inter_geoms,
        drivable=drivable,
        skipped=chk.problems,
        notes=notes,
    )


def _why_missing(fid: int, all_lanes: np.ndarray) -> str:
    return " (lane skipped)" if fid in set(all_lanes.tolist()) else ""


def _fill_lane_speeds(speed: np.ndarray, group: np.ndarray, notes: list[str]) -> np.ndarray:
    """Null speed limits take the fastest lane of the same group, else DEFAULT_SPEED."""
    speed = speed.astype(float).copy()
    bad = ~(np.isfinite(speed) & (speed > 0))
    if not bad.any():
        return speed
    for g in np.unique(group[bad]):
        mine = group == g
        known = speed[mine & ~bad]
        speed[mine & bad] = known.max() if known.size else DEFAULT_SPEED
    notes.append(f"{int(bad.sum())} lanes without a speed limit took their group's (or {DEFAULT_SPEED} m/s)")
    return speed
