"""Writer of small maps in the exact nuPlan GeoPackage schema, for tests and benchmarks.

Maps are laid out in local metres around a UTM origin, then stored as nuPlan stores them: lon/lat
(EPSG:4326) registered in the GeoPackage, a ``meta`` table naming the projected CRS, fid == lane_fid,
boundaries shared by neighbouring lanes, one baseline per lane and connector, traffic-light stop line
fids as comma-separated strings and every layer present (empty where unused). Right-hand traffic.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import LineString, Point, Polygon

from networks.nuplan.schema import CRS_KEY, LAYERS, OTHER_LAYERS, STORAGE_CRS

LAS_VEGAS_CRS = "epsg:32611"
LAS_VEGAS_ORIGIN = (664000.0, 3996000.0)  # UTM 11N metres near the Las Vegas strip
LANE_WIDTH = 3.5
STEP = 2.0  # m between baseline vertices on curves

# boundary_type_fid values (nuPlan maps, as nuplan-devkit's nuplan/common/maps/nuplan_map/ reads them)
DIVIDER, ROADSIDE, VIRTUAL = 0, 2, 3

# column kinds per layer beyond fid: "i" nullable integer, "f" float, "s" string
COLUMNS: dict[str, dict[str, str]] = {
    "lanes_polygons": {"lane_fid": "i", "lane_group_fid": "i", "lane_index": "i", "speed_limit_mps": "f",
                       "left_boundary_fid": "i", "right_boundary_fid": "i", "creator_id": "i"},
    "baseline_paths": {"lane_fid": "i", "lane_connector_fid": "i", "path_type_fid": "i"},
    "lane_connectors": {"exit_lane_fid": "i", "entry_lane_fid": "i", "exit_lane_group_fid": "i",
                        "entry_lane_group_fid": "i", "lane_group_connector_fid": "i", "speed_limit_mps": "f",
                        "traffic_light_stop_line_fids": "s", "intersection_fid": "i", "turn_type_fid": "i"},
    "lane_groups_polygons": {"left_boundary_fid": "i", "right_boundary_fid": "i"},
    "lane_group_connectors": {"from_lane_group_fid": "i", "to_lane_group_fid": "i", "intersection_fid": "i"},
    "intersections": {"intersection_type_fid": "i"},
    "boundaries": {"boundary_type_fid": "i"},
    "gen_lane_connectors_scaled_width_polygons": {"lane_connector_fid": "i", "left_boundary_fid": "i",
                                                  "right_boundary_fid": "i"},
    "road_segments": {},
    "generic_drivable_areas": {},
    "carpark_areas": {},
    "stop_polygons": {"stop_polygon_type_fid": "i", "lane_fid": "i"},
    "crosswalks": {},
    "walkways": {},
    "traffic_lights": {"lane_connector_fid": "i"},
    "dubins_nodes": {},
}


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def hermite(p0, h0: float, p1, h1: float, step: float = 1.0) -> np.ndarray:
    """Cubic Hermite curve from p0 (heading h0) to p1 (heading h1): a smooth connector baseline."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    chord = float(np.linalg.norm(p1 - p0))
    n = max(3, math.ceil(chord / step) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    m0 = chord * np.array([math.cos(h0), math.sin(h0)])
    m1 = chord * np.array([math.cos(h1), math.sin(h1)])
    h00, h10, h01, h11 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t, -2 * t**3 + 3 * t**2, t**3 - t**2
    return h00 * p0 + h10 * m0 + h01 * p1 + h11 * m1


def arc(center, radius: float, a0: float, a1: float, step: float = STEP) -> np.ndarray:
    """Points on a circle from angle a0 to a1 (radians), about ``step`` m apart."""
    n = max(2, math.ceil(abs(a1 - a0) * radius / step) + 1)
    a = np.linspace(a0, a1, n)
    return np.column_stack([center[0] + radius * np.cos(a), center[1] + radius * np.sin(a)])


def offset(line: np.ndarray, d: float) -> np.ndarray:
    """Polyline shifted d metres to its left (vertex normals are bisectors)."""
    line = np.asarray(line, float)
    seg = np.diff(line, axis=0)
    u = seg / np.linalg.norm(seg, axis=1, keepdims=True)
    normals = np.stack([-u[:, 1], u[:, 0]], axis=1)
    vn = np.vstack([normals[:1], normals[:-1] + normals[1:], normals[-1:]])
    vn /= np.linalg.norm(vn, axis=1, keepdims=True)
    cos_half = np.ones(len(line))
    cos_half[1:-1] = np.einsum("ij,ij->i", vn[1:-1], normals[1:])
    return line + d * vn / np.maximum(cos_half, 0.2)[:, None]


def heading(line: np.ndarray, end: bool) -> float:
    d = line[-1] - line[-2] if end else line[1] - line[0]
    return math.atan2(d[1], d[0])


@dataclass
class _Feature:
    fid: int
    geom: shapely.Geometry | None
    attrs: dict


@dataclass
class MapBuilder:
    """Accumulates nuPlan features in local metres; ``write`` stores them as a nuPlan map.gpkg."""

    crs: str = LAS_VEGAS_CRS
    origin: tuple[float, float] = LAS_VEGAS_ORIGIN
    layers: dict[str, list[_Feature]] = field(default_factory=lambda: {n: [] for n in (*LAYERS, *OTHER_LAYERS)})
    lane_lines: dict[int, np.ndarray] = field(default_factory=dict)
    lane_group_of: dict[int, int] = field(default_factory=dict)
    lane_width: dict[int, float] = field(default_factory=dict)
    group_connectors: dict[tuple[int, int], int] = field(default_factory=dict)
    _next: int = 1

    def _fid(self) -> int:
        self._next += 1
        return self._next - 1

    def add(self, layer: str, geom: shapely.Geometry | None, **attrs) -> int:
        fid = self._fid()
        self.layers[layer].append(_Feature(fid, geom, attrs))
        return fid

    def boundary(self, line: np.ndarray, kind: int) -> int:
        return self.add("boundaries", LineString(line), boundary_type_fid=kind)

    def lane_group(self, lines: list[np.ndarray], width: float = LANE_WIDTH, speed: float | None = 15.0,
                   road_segment: bool = True) -> list[int]:
        """One roadblock: baselines leftmost first. Returns the lane fids (leftmost first)."""
        lines = [np.asarray(line, float) for line in lines]
        left0 = self.boundary(offset(lines[0], width / 2), ROADSIDE)
        lefts, rights = [left0], []
        for k, line in enumerate(lines):
            last = k == len(lines) - 1
            right_line = offset(line, -width / 2)
            # the roadside boundary is stored against travel direction: directions need not match
            rights.append(self.boundary(right_line[::-1] if last else right_line, ROADSIDE if last else DIVIDER))
            lefts.append(rights[-1])
        polys = [LineString(line).buffer(width / 2, cap_style="flat") for line in lines]
        group_poly = shapely.union_all(polys).buffer(0.01)
        group = self.add("lane_groups_polygons", group_poly, left_boundary_fid=left0, right_boundary_fid=rights[-1])
        if road_segment:
            self.add("road_segments", group_poly)
        fids = []
        for k, (line, poly) in enumerate(zip(lines, polys)):
            fid = self._fid()
            self.layers["lanes_polygons"].append(_Feature(fid, poly, dict(
                lane_fid=fid, lane_group_fid=group, lane_index=k, speed_limit_mps=speed,
                left_boundary_fid=lefts[k], right_boundary_fid=rights[k], creator_id=0)))
            self.add("baseline_paths", LineString(line), lane_fid=fid, lane_connector_fid=None, path_type_fid=0)
            self.lane_lines[fid], self.lane_group_of[fid], self.lane_width[fid] = line, group, width
            fids.append(fid)
        return fids

    def connector(self, exit_lane: int, entry_lane: int, line: np.ndarray | None = None, speed: float | None = None,
                  stop_lines: tuple[int, ...] = (), intersection: int | None = None, turn: int = 0) -> int:
        """A connector from the end of exit_lane (upstream) to the start of entry_lane (downstream)."""
        a, b = self.lane_lines[exit_lane], self.lane_lines[entry_lane]
        if line is None:
            line = hermite(a[-1], heading(a, True), b[0], heading(b, False))
        ga, gb = self.lane_group_of[exit_lane], self.lane_group_of[entry_lane]
        key = (ga, gb)
        w = self.lane_width[exit_lane]
        poly = LineString(line).buffer(w / 2, cap_style="flat")
        if key not in self.group_connectors:
            self.group_connectors[key] = self.add("lane_group_connectors", poly, from_lane_group_fid=ga,
                                                  to_lane_group_fid=gb, intersection_fid=intersection)
        else:
            feat = next(f for f in self.layers["lane_group_connectors"] if f.fid == self.group_connectors[key])
            feat.geom = shapely.union(feat.geom, poly)
        fid = self.add("lane_connectors", LineString(line), exit_lane_fid=exit_lane, entry_lane_fid=entry_lane,
                       exit_lane_group_fid=ga, entry_lane_group_fid=gb,
                       lane_group_connector_fid=self.group_connectors[key], speed_limit_mps=speed,
                       traffic_light_stop_line_fids=",".join(str(s) for s in stop_lines),
                       intersection_fid=intersection, turn_type_fid=turn)
        self.add("baseline_paths", LineString(line), lane_fid=None, lane_connector_fid=fid, path_type_fid=0)
        lb = self.boundary(offset(line, w / 2), VIRTUAL)
        rb = self.boundary(offset(line, -w / 2), VIRTUAL)
        self.add("gen_lane_connectors_scaled_width_polygons", poly, lane_connector_fid=fid,
                 left_boundary_fid=lb, right_boundary_fid=rb)
        return fid

    def continue_lanes(self, exits: list[int], entries: list[int]) -> list[int]:
        """Straight connectors exits[k] -> entries[k] (consecutive lane groups outside intersections)."""
        return [self.connector(a, b) for a, b in zip(exits, entries)]

    # --- storage ---------------------------------------------------------------------------

    def write(self, path: str | Path, meta: dict[str, str | None] | None = None) -> Path:
        """Write every layer (empty ones too) as nuPlan stores them; returns the path.

        ``meta`` adds or overrides rows of the meta table; a None value drops that key."""
        import pyogrio  # noqa: PLC0415
        from pyproj import CRS, Transformer  # noqa: PLC0415

        path = Path(path)
        if path.exists():
            path.unlink()
        to_lonlat = Transformer.from_crs(CRS.from_user_input(self.crs), CRS.from_user_input(STORAGE_CRS),
                                         always_xy=True)
        ox, oy = self.origin

        def fn(xy: np.ndarray) -> np.ndarray:
            lon, lat = to_lonlat.transform(xy[:, 0] + ox, xy[:, 1] + oy)
            return np.column_stack([lon, lat])

        wkt = CRS.from_user_input(STORAGE_CRS).to_wkt()
        pyogrio.set_gdal_config_options({"OGR_SQLITE_SYNCHRONOUS": "OFF"})  # 15x faster; a test file needs no fsync
        try:
            self._write_layers(path, fn, wkt, meta)
        finally:
            pyogrio.set_gdal_config_options({"OGR_SQLITE_SYNCHRONOUS": None})
        return path

    def _write_layers(self, path: Path, fn, wkt: str, meta: dict[str, str] | None) -> None:
        import pyogrio.raw  # noqa: PLC0415

        first = True
        for name, feats in self.layers.items():
            if name == "meta":
                continue
            gtype = LAYERS[name][0] if name in LAYERS else OTHER_LAYERS[name]
            geoms = shapely.transform(np.array([f.geom for f in feats], dtype=object), fn)
            if gtype == "Polygon":  # unions may give MultiPolygons: store the largest part as nuPlan has Polygons
                geoms = np.array([_largest(g) for g in geoms], dtype=object)
            data, names, masks = [np.array([f.fid for f in feats], dtype=np.int64)], ["fid"], [None]
            for col, kind in COLUMNS[name].items():
                vals = [f.attrs.get(col) for f in feats]
                names.append(col)
                if kind == "s":
                    data.append(np.array(["" if v is None else str(v) for v in vals], dtype=object))
                    masks.append(None)
                elif kind == "f":
                    data.append(np.array([np.nan if v is None else float(v) for v in vals], dtype=float))
                    masks.append(None)
                else:
                    data.append(np.array([0 if v is None else int(v) for v in vals], dtype=np.int64))
                    masks.append(np.array([v is None for v in vals], dtype=bool))
            pyogrio.raw.write(str(path), shapely.to_wkb(geoms) if len(feats) else np.array([], dtype=object),
                              data, names, field_mask=masks, layer=name, driver="GPKG", geometry_type=gtype,
                              crs=wkt, append=not first)
            first = False
        rows = {"version": "testmap-1", CRS_KEY: self.crs, **(meta or {})}
        rows = {k: v for k, v in rows.items() if v is not None}
        pyogrio.raw.write(str(path), None, [np.array(list(rows), dtype=object), np.array(list(rows.values()),
                          dtype=object)], ["key", "value"], layer="meta", driver="GPKG", append=True)


def _largest(g):
    if g is None or g.geom_type == "Polygon":
        return g
    parts = [p for p in shapely.get_parts(g) if p.geom_type == "Polygon"]
    return max(parts, key=lambda p: p.area) if parts else g


# --- the test maps -------------------------------------------------------------------------


def _parallel(line: np.ndarray, n: int, width: float = LANE_WIDTH) -> list[np.ndarray]:
    """n lane baselines, leftmost first, the leftmost on ``line``."""
    return [offset(line, -k * width) for k in range(n)]


def _straight_line(x0: float, x1: float, y: float = 0.0) -> np.ndarray:
    return np.array([[x0, y], [x1, y]], float)


GAP = 5.0  # m of connector between consecutive lane groups


def straight_builder() -> MapBuilder:
    """The straight map before writing (tests corrupt it to make bad inputs)."""
    b = MapBuilder()
    a = b.lane_group(_parallel(_straight_line(0, 300), 3), speed=20.0)
    c = b.lane_group(_parallel(_straight_line(300 + GAP, 605), 3), speed=20.0)
    b.continue_lanes(a, c)
    b.add("carpark_areas", Polygon([(100, 20), (160, 20), (160, 60), (100, 60)]))
    return b


def straight(path: str | Path) -> Path:
    """A straight 3-lane segment: two lane groups of 300 m joined by 5 m connectors, a car park beside."""
    return straight_builder().write(path)


def onramp(path: str | Path) -> Path:
    """Three lanes joined by a one-lane ramp; an acceleration lane merges into the rightmost lane."""
    b = MapBuilder()
    a = b.lane_group(_parallel(_straight_line(0, 200), 3), speed=20.0)
    mid = b.lane_group(_parallel(_straight_line(200 + GAP, 405), 4), speed=20.0)
    c = b.lane_group(_parallel(_straight_line(405 + GAP, 700), 3), speed=20.0)
    ramp_line = hermite((20.0, -45.0), 0.0, (200.0, -3 * LANE_WIDTH), 0.0, step=STEP)
    (ramp,) = b.lane_group([ramp_line], speed=15.0)
    b.continue_lanes(a, mid[:3])
    b.connector(ramp, mid[3])
    b.continue_lanes(mid[:3], c)
    b.connector(mid[3], c[2])  # the acceleration lane merges
    return b.write(path)


def lanedrop(path: str | Path) -> Path:
    """Three lanes become two; the dropped (rightmost) lane ends 30 m before the others in its group."""
    b = MapBuilder()
    lines = _parallel(_straight_line(0, 300), 3)
    lines[2] = _straight_line(0, 270, -2 * LANE_WIDTH)
    a = b.lane_group(lines, speed=20.0)
    c = b.lane_group(_parallel(_straight_line(300 + GAP, 600), 2), speed=20.0)
    b.continue_lanes(a[:2], c)
    b.connector(a[2], c[1])  # merge: a long connector from the early lane end
    return b.write(path)


def curved(path: str | Path) -> Path:
    """A 3-lane road: a straight, a 150 m radius 90-degree left bend, a straight (5 m connectors between)."""
    b = MapBuilder()
    r = 150.0
    before = _straight_line(-150, 0)
    bend = arc((0.0, r), r, -math.pi / 2 + GAP / r, -GAP / r)
    after = np.array([[r, r], [r, r + 150]])
    groups = [b.lane_group(_parallel(line, 3), speed=18.0) for line in (before, bend, after)]
    b.continue_lanes(groups[0], groups[1])
    b.continue_lanes(groups[1], groups[2])
    return b.write(path)


def grid_city(path: str | Path, nx: int = 1, ny: int = 1, block: float = 200.0, lanes: int = 2,
              half: float = 14.0, stub: float = 150.0, speed: float = 13.4) -> Path:
    """nx x ny signalised 4-way intersections ``block`` m apart, fringe roads ``stub`` m long.

    Straight and left-turn connectors carry traffic-light stop lines; right turns are unsignalised.
    """
    b = MapBuilder()
    centres = {(i, j): np.array([i * block, j * block], float) for i in range(nx) for j in range(ny)}
    inter = {}
    for key, c in centres.items():
        inter[key] = b.add("intersections", Polygon([(c[0] - half, c[1] - half), (c[0] + half, c[1] - half),
                                                     (c[0] + half, c[1] + half), (c[0] - half, c[1] + half)]),
                           intersection_type_fid=1)
    incoming: dict[tuple, list[tuple[np.ndarray, list[int]]]] = {k: [] for k in centres}
    outgoing: dict[tuple, list[tuple[np.ndarray, list[int]]]] = {k: [] for k in centres}

    def road(p0: np.ndarray, p1: np.ndarray) -> list[int]:
        d = _unit(p1 - p0)
        right = np.array([d[1], -d[0]])
        lines = [np.array([p0 + right * (LANE_WIDTH / 2 + k * LANE_WIDTH),
                           p1 + right * (LANE_WIDTH / 2 + k * LANE_WIDTH)]) for k in range(lanes)]
        return b.lane_group(lines, speed=speed)

    dirs = [np.array(v, float) for v in ((1, 0), (0, 1), (-1, 0), (0, -1))]
    for key, c in centres.items():
        for d in dirs:
            nb = (key[0] + int(d[0]), key[1] + int(d[1]))
            if nb in centres:  # one directed road c -> nb; the reverse one is made from nb's side
                fids = road(c + d * half, centres[nb] - d * half)
                outgoing[key].append((d, fids))
                incoming[nb].append((d, fids))
            else:  # fringe: an outbound and an inbound stub
                outgoing[key].append((d, road(c + d * half, c + d * (half + stub))))
                incoming[key].append((-d, road(c + d * (half + stub), c + d * half)))
    for key, c in centres.items():
        for d_in, in_fids in incoming[key]:
            end = b.lane_lines[in_fids[0]][-1]
            stop = b.add("stop_polygons", Point(end).buffer(1.0), stop_polygon_type_fid=2, lane_fid=in_fids[0])
            for d_out, out_fids in outgoing[key]:
                cross = d_in[0] * d_out[1] - d_in[1] * d_out[0]
                dot = float(d_in @ d_out)
                if dot > 0.5:  # straight
                    for a, z in zip(in_fids, out_fids):
                        b.connector(a, z, stop_lines=(stop,), intersection=inter[key], turn=0)
                elif cross > 0.5:  # left
                    b.connector(in_fids[0], out_fids[0], stop_lines=(stop,), intersection=inter[key], turn=1,
                                speed=8.0)
                elif cross < -0.5:  # right: unsignalised, no speed limit (takes its neighbours')
                    b.connector(in_fids[-1], out_fids[-1], intersection=inter[key], turn=2)
            b.add("traffic_lights", Point(end), lane_connector_fid=None)
        b.add("crosswalks", Polygon([(c[0] + half, c[1] - half), (c[0] + half + 3, c[1] - half),
                                     (c[0] + half + 3, c[1] + half), (c[0] + half, c[1] + half)]))
    return b.write(path)


def intersection(path: str | Path) -> Path:
    """One signalised 4-way intersection, two lanes each way, 150 m approaches."""
    return grid_city(path, 1, 1)


TEST_MAPS: dict[str, Callable[[str | Path], Path]] = {
    "straight": straight,
    "onramp": onramp,
    "lanedrop": lanedrop,
    "curved": curved,
    "intersection": intersection,
}
