"""Cut a region out of a city map: whole lane groups that touch it, and the connectors between them.

A whole nuPlan city has tens of thousands of lanes; most runs need a few hundred metres of it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import shapely
from shapely.geometry import Point, box

from networks.errors import UserError
from networks.nuplan.model import NuplanMap, linestrings

AREA_MARGIN = 20.0  # m of drivable area kept around the cropped lanes


def parse_floats(text: str, n: int, flag: str) -> tuple[float, ...]:
    """'1,2,3' -> (1.0, 2.0, 3.0), exactly n finite numbers, else UserError naming the flag."""
    try:
        vals = tuple(float(v) for v in str(text).split(","))
    except ValueError:
        vals = ()
    if len(vals) != n or not all(np.isfinite(vals)):
        raise UserError(f"{flag} expects {n} comma-separated numbers, got '{text}'")
    return vals


def around(x: float, y: float, r: float):
    if r <= 0:
        raise UserError(f"--around radius must be positive, got {r}")
    return Point(x, y).buffer(r, quad_segs=32)


def bbox(x0: float, y0: float, x1: float, y1: float):
    if x1 <= x0 or y1 <= y0:
        raise UserError(f"--bbox needs X0 < X1 and Y0 < Y1, got {x0},{y0},{x1},{y1}")
    return box(x0, y0, x1, y1)


def crop(m: NuplanMap, region) -> NuplanMap:
    """The lane groups with any baseline inside ``region``, whole, and connectors among them."""
    hit = shapely.intersects(linestrings(m.lane_line), region)
    groups = np.unique(m.lane_group[hit])
    lane_keep = np.isin(m.lane_group, groups)
    if not lane_keep.any():
        xmin, ymin, xmax, ymax = shapely.total_bounds(linestrings(m.lane_line))
        raise UserError(
            f"{m.source}: the crop region contains no lanes (the map spans x {xmin:.0f}..{xmax:.0f}, "
            f"y {ymin:.0f}..{ymax:.0f})"
        )
    kept = set(m.lane_fid[lane_keep].tolist())
    conn_keep = np.array([int(a) in kept and int(b) in kept for a, b in zip(m.conn_exit, m.conn_entry)], dtype=bool)
    lines = [m.lane_line[i] for i in np.flatnonzero(lane_keep)]
    pts = np.concatenate(lines)
    clip = box(*pts.min(axis=0), *pts.max(axis=0)).buffer(AREA_MARGIN, join_style="mitre")
    drivable = [g for g in shapely.intersection(np.array(m.drivable, dtype=object), clip) if not g.is_empty] \
        if m.drivable else []
    used_inters = {int(i) for i in m.conn_intersection[conn_keep] if i >= 0}
    ci = np.flatnonzero(conn_keep)
    return dataclasses.replace(
        m,
        lane_fid=m.lane_fid[lane_keep],
        lane_group=m.lane_group[lane_keep],
        lane_index=m.lane_index[lane_keep],
        lane_speed=m.lane_speed[lane_keep],
        lane_width=m.lane_width[lane_keep],
        lane_line=lines,
        conn_fid=m.conn_fid[conn_keep],
        conn_exit=m.conn_exit[conn_keep],
        conn_entry=m.conn_entry[conn_keep],
        conn_speed=m.conn_speed[conn_keep],
        conn_stop_lines=[m.conn_stop_lines[i] for i in ci],
        conn_intersection=m.conn_intersection[conn_keep],
        conn_line=[m.conn_line[i] for i in ci],
        intersections={k: v for k, v in m.intersections.items() if k in used_inters},
        drivable=drivable,
        notes=[*m.notes, f"cropped to {int(lane_keep.sum())} of {m.n_lanes} lanes and {int(conn_keep.sum())} of "
                         f"{m.n_connectors} connectors"],
    )
