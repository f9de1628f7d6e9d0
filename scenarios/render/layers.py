"""The static map layer: lane areas, junctions and lane markings, built once per render.

Every lane becomes one polygon of a single PolyCollection and every marking one segment list of a
LineCollection, so a frame redraws the map with two artist calls whatever the network's size.
"""
from __future__ import annotations

import numpy as np
import shapely
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection, PolyCollection
from shapely.geometry import LineString

from networks.lanemap import LaneMap

from .style import Style


def lane_polygons(lm: LaneMap) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(normal lane outlines, junction outlines incl. internal lanes) as [P, 2] arrays."""
    ok = lm.length > 1e-6
    idx = np.flatnonzero(ok)
    lines = np.array([LineString(lm.centerline(i)) for i in idx], dtype=object)
    polys = shapely.buffer(lines, lm.width[idx] / 2.0, cap_style="flat")
    normal, junction = [], [np.asarray(s, float) for s in lm.junction_shapes]
    for i, poly in zip(idx, polys):
        for part in shapely.get_parts(poly):
            if part.geom_type == "Polygon" and not part.is_empty:
                (junction if lm.is_internal[i] else normal).append(np.asarray(part.exterior.coords)[:, :2])
    return normal, junction


def lane_markings(lm: LaneMap) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(dashed lines between neighbouring lanes, solid road edges) of the normal lanes."""
    dashed, solid = [], []
    for i in np.flatnonzero(~lm.is_internal & (lm.length > 1e-6)):
        line = LineString(lm.centerline(i))
        half = lm.width[i] / 2.0
        right = np.asarray(shapely.offset_curve(line, -half).coords)
        (dashed if lm.right[i] >= 0 else solid).append(right)
        if lm.left[i] < 0:
            solid.append(np.asarray(shapely.offset_curve(line, half).coords))
    return [d for d in dashed if len(d) >= 2], [s for s in solid if len(s) >= 2]


def draw_map(ax: Axes, lm: LaneMap, style: Style) -> list:
    """Add the map artists to `ax` (once); returns them."""
    normal, junction = lane_polygons(lm)
    dashed, solid = lane_markings(lm)
    arts = [
        PolyCollection(junction, facecolors=style.junction, edgecolors="none", zorder=0.5),
        PolyCollection(normal, facecolors=style.road, edgecolors="none", zorder=0.6),
        LineCollection(dashed, colors=style.marking, linewidths=0.8, linestyles=(0, (4, 4)), zorder=1),
        LineCollection(solid, colors=style.marking, linewidths=1.2, zorder=1),
    ]
    for a in arts:
        ax.add_collection(a, autolim=False)
    return arts
