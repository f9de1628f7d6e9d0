"""The map's drivable area beside the net as a SUMO polygon file, and its reader for LaneMap.

nuPlan's drivable area (road segments, intersections, generic drivable areas, car parks) is wider than
SUMO's lanes; the drivable-area metric and energy should see the map's. SUMO polygons have no holes,
so holes are stored as polygons of type ``drivable.hole`` and subtracted on reading.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import Polygon

AREA_TYPE, HOLE_TYPE = "drivable", "drivable.hole"
SUFFIX = ".drivable.poly.xml"


def drivable_path(net: Path) -> Path:
    """``OUT.net.xml`` -> ``OUT.drivable.poly.xml`` (the file LaneMap looks for)."""
    from networks.nuplan.idmap import stem  # noqa: PLC0415

    return net.with_name(stem(net) + SUFFIX)


def _fmt(ring) -> str:
    return " ".join(f"{x:.2f},{y:.2f}" for x, y in np.asarray(ring.coords)[:, :2])


def write_drivable(geoms: list, path: Path) -> int:
    """Union the areas and write them; returns the number of polygons written."""
    area = shapely.union_all(np.array(geoms, dtype=object)) if geoms else Polygon()
    polys = [p for p in shapely.get_parts(area) if p.geom_type == "Polygon" and p.area > 0]
    lines = ['<additional>']
    for k, p in enumerate(polys):
        lines.append(f'  <poly id="drivable_{k}" type="{AREA_TYPE}" color="0.5,0.5,0.5" fill="1" layer="-2" '
                     f'shape="{_fmt(p.exterior)}"/>')
        for h, ring in enumerate(p.interiors):
            lines.append(f'  <poly id="drivable_{k}_hole_{h}" type="{HOLE_TYPE}" color="1,1,1" fill="1" layer="-1" '
                         f'shape="{_fmt(ring)}"/>')
    lines.append("</additional>\n")
    path.write_text("\n".join(lines))
    return len(polys)


def read_drivable(path: Path):
    """The area in a drivable polygon file (a shapely geometry), or None if the file is absent."""
    if not path.is_file():
        return None
    areas, holes = [], []
    for _event, el in ET.iterparse(path):
        if el.tag != "poly":
            continue
        pts = np.array([[float(v) for v in p.split(",")[:2]] for p in el.get("shape", "").split()])
        if len(pts) >= 3:
            (holes if el.get("type") == HOLE_TYPE else areas).append(shapely.make_valid(Polygon(pts)))
        el.clear()
    area = shapely.union_all(areas) if areas else Polygon()
    return shapely.difference(area, shapely.union_all(holes)) if holes else area
