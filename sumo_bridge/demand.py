"""Background demand: a SUMO route file with the traffic-model vTypes, a pre-filled road and inflows.

Demand is given as a density (vehicles per km per lane); the road is pre-filled at that density so a
run starts in flowing traffic, and the entry edges feed a matching flow q = k v.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from networks.lanemap import LaneMap
from networks.routes import edge_lane_indices, edge_sizes

from .traffic_models import vtype_attributes
from .vehicle import VehicleParams

BACKGROUND_TYPE, EGO_TYPE = "background", "ego"


@dataclass
class EgoStart:
    """Where the ego departs; written first in the route file so SUMO inserts it before any background."""

    vid: str
    route_index: int  # index of its first edge on the main route
    lane: int
    pos: float
    speed: float
    depart: float = 0.0  # s; later than 0 lets side traffic (ramps, crossing streets) arrive first


@dataclass
class Demand:
    route_edges: list[str]  # main route, first to last edge
    edge_lengths: list[float]
    edge_lanes: list[int]  # lanes per edge the background may drive
    speed: float  # typical free-flow speed on the route, m/s
    density: float = 20.0  # vehicles / km / lane
    extra_sources: list[tuple[list[str], float]] = field(default_factory=list)  # (route edges, vehicles/hour)
    keep_clear: tuple[float, float] = (0.0, 0.0)  # route positions [s0, s1] left empty for the ego
    keep_clear_lane: int = -1  # lane index kept clear (-1: all lanes)
    ego: EgoStart | None = None
    edge_lane_index: list[list[int]] = field(default_factory=list)  # their SUMO indices ([] : 0..edge_lanes-1;
    # a bicycle lane at index 0 of an OSM road makes them 1..n)


def free_speed(lm: LaneMap, edges: list[str]) -> float:
    """The typical free-flow speed of traffic entering `edges`: 80 % of the first lane's limit, m/s."""
    return 0.8 * float(lm.speed_limit[lm.lanes_of(edges[0])[0]])


def route_demand(lm: LaneMap, edges: list[str], density: float,
                 extra_sources: list[tuple[list[str], float]] = ()) -> Demand:
    """The background along `edges` at `density` (vehicles/km/lane), pre-filled and fed at q = k v, plus
    `extra_sources`; scenes add the ego and its clear gap to it, recordings use it as it is."""
    lengths, counts = edge_sizes(lm, edges)
    return Demand(route_edges=list(edges), edge_lengths=lengths, edge_lanes=counts, speed=free_speed(lm, edges),
                  density=density, extra_sources=list(extra_sources), edge_lane_index=edge_lane_indices(lm, edges))


def _attrs(d: dict[str, str]) -> str:
    return " ".join(f"{k}={quoteattr(str(v))}" for k, v in d.items())


def _prefill(demand: Demand, rng: np.random.Generator) -> list[tuple[int, int, float]]:
    """(edge index on the route, lane, position on edge) of vehicles spread at the demand density."""
    spacing = 1000.0 / max(demand.density, 1e-6)
    out, offset = [], 0.0
    for k, (length, lanes) in enumerate(zip(demand.edge_lengths, demand.edge_lanes)):
        indices = demand.edge_lane_index[k] if demand.edge_lane_index else range(lanes)
        for lane in indices:
            pos = rng.uniform(5.0, spacing)
            while pos < length - 10.0:
                s0, s1 = demand.keep_clear
                if not (s0 <= offset + pos <= s1 and demand.keep_clear_lane in (-1, lane)):
                    out.append((offset + pos, k, lane, pos))
                pos += spacing * rng.uniform(0.7, 1.3)
        offset += length
    # front first: each vehicle then only needs a safe gap to its leader, never to a follower
    return [(k, lane, pos) for _, k, lane, pos in sorted(out, reverse=True)]


def write_route_file(path: Path, demand: Demand, traffic_model: str, seed: int,
                     ego: VehicleParams = VehicleParams(), model_overrides: dict[str, str] | None = None) -> Path:
    """Write vTypes (background + ego), routes r<k> (the main route from its k-th edge), the ego, the
    pre-filled background and the inflows."""
    rng = np.random.default_rng(seed)
    bg = vtype_attributes(traffic_model, model_overrides)
    ego_type = {**bg, "length": f"{ego.length:.3f}", "width": f"{ego.width:.3f}", "speedDev": "0", "sigma": "0",
                "color": "1,0,0"}
    lines = ["<routes>",
             f"  <vType id={quoteattr(BACKGROUND_TYPE)} {_attrs(bg)}/>",
             f"  <vType id={quoteattr(EGO_TYPE)} {_attrs(ego_type)}/>",
]
    lines += [f'  <route id="r{k}" edges={quoteattr(" ".join(demand.route_edges[k:]))}/>'
              for k in range(len(demand.route_edges))]
    ego_line = []
    if demand.ego is not None:
        e = demand.ego
        ego_line = [f'  <vehicle id={quoteattr(e.vid)} type="{EGO_TYPE}" route="r{e.route_index}" '
                    f'depart="{e.depart:.1f}" departLane="{e.lane}" departPos="{e.pos:.2f}" departSpeed="{e.speed:.2f}"/>']
    if demand.ego is not None and demand.ego.depart <= 0:
        lines += ego_line  # first of all that depart at 0, so SUMO inserts it before the background
        ego_line = []
    for n, (edge_k, lane, pos) in enumerate(_prefill(demand, rng)):
        lines.append(f'  <vehicle id="bg{n}" type="{BACKGROUND_TYPE}" route="r{edge_k}" depart="0" '
                     f'departLane="{lane}" departPos="{pos:.1f}" departSpeed="max"/>')
    flow = demand.density * demand.edge_lanes[0] * demand.speed * 3.6
    sources = [('route="r0"', flow)] + [(f'from="{e[0]}" to="{e[-1]}"', q) for e, q in demand.extra_sources]
    for j, (where, vph) in enumerate(sources):
        if vph < 0.5:  # an empty road: SUMO rejects a flow of 0 vehicles per hour
            continue
        lines.append(f'  <flow id="in{j}" type="{BACKGROUND_TYPE}" begin="0" end="86400" vehsPerHour="{vph:.0f}" '
                     f'{where} departLane="best" departSpeed="max"/>')
    # SUMO ignores entries out of departure order: a later ego goes after everything departing at 0
    path.write_text("\n".join(lines + ego_line + ["</routes>"]) + "\n")
    return path
