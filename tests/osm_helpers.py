"""Small OpenStreetMap files written by the tests and the real-roads benchmark (no real map is in the repository).

A motorway (one carriageway, one-way), an on-ramp joining it, a cycle path beside it: what netconvert's OSM
import meets on a real motorway extract. Coordinates are lon/lat around 48 N, 11 E, about 1 m per unit.
"""
from __future__ import annotations

from pathlib import Path

LAT0, LON0, DLAT, DLON = 48.0, 11.0, 1 / 111200.0, 1 / 74400.0  # about 1 m per unit at 48 N


def write_osm(path: Path, motorway: bool = True, length: float = 3000.0, lanes: int = 2,
              ramp_at: float | None = 1500.0, nodes_every: float = 500.0) -> Path:
    """A `length` m `lanes`-lane motorway with an on-ramp joining at `ramp_at` m (None: none) and a cycle path
    beside it; motorway=False writes only footways and the cycle path (no road a car may drive)."""
    n = int(round(length / nodes_every))
    road_nodes = [(100 + k, nodes_every * k, 0.0) for k in range(n + 1)]
    ramp = ramp_at is not None
    join = min(road_nodes[1:-1], key=lambda node: abs(node[1] - ramp_at)) if ramp else None  # ends on a road node
    nodes = list(road_nodes) + ([(200, join[1] - 900.0, -120.0)] if ramp else [])
    nodes += [(300 + k, length * k / 4, 40.0) for k in range(5)]
    road = {"highway": "motorway", "lanes": str(lanes), "oneway": "yes", "maxspeed": "120"} if motorway else \
        {"highway": "footway"}
    ways = [(1, [i for i, _x, _y in road_nodes], road), (3, [300 + k for k in range(5)], {"highway": "cycleway"})]
    if motorway and ramp:
        ways.append((2, [200, join[0]], {"highway": "motorway_link", "lanes": "1", "oneway": "yes"}))
    lines = [f'<node id="{i}" lat="{LAT0 + y * DLAT:.7f}" lon="{LON0 + x * DLON:.7f}" version="1"/>'
             for i, x, y in nodes]
    for i, refs, tags in ways:
        lines.append(f'<way id="{i}" version="1">' + "".join(f'<nd ref="{r}"/>' for r in refs)
                     + "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items()) + "</way>")
    path.write_text('<?xml version="1.0" encoding="UTF-8"?>\n<osm version="0.6" generator="test">\n'
                    + "\n".join(lines) + "\n</osm>\n")
    return path
