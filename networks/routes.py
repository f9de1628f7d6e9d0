"""Routes over a network's edge graph, derived from LaneMap's lane connections."""
from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np

from .errors import UserError
from .lanemap import LaneMap
from .lanewalk import walk


def edge_graph(lm: LaneMap) -> dict[int, set[int]]:
    """Normal edge -> normal edges reachable through one junction (internal lanes skipped)."""
    graph: dict[int, set[int]] = {}
    for i in np.flatnonzero(~lm.is_internal):
        out = graph.setdefault(int(lm.edge_of[i]), set())
        stack, seen = list(lm.successors[i]), set()
        while stack:
            j = int(stack.pop())
            if j in seen:
                continue
            seen.add(j)
            if lm.is_internal[j]:
                stack.extend(lm.successors[j])
            else:
                out.add(int(lm.edge_of[j]))
    return graph


def _edge_length(lm: LaneMap) -> dict[int, float]:
    out: dict[int, float] = {}
    for i in np.flatnonzero(~lm.is_internal):
        e = int(lm.edge_of[i])
        out[e] = max(out.get(e, 0.0), float(lm.length[i]))
    return out


@dataclass(frozen=True)
class RouteChoice:
    """The ego's main route and why it was chosen (recorded in result.json)."""

    edges: list[str]
    length: float  # m, summed edge lengths
    reason: str

    def to_dict(self) -> dict:
        return {"edges": self.edges, "length_m": round(self.length, 1), "reason": self.reason}


def _longest(graph: dict[int, set[int]], length: dict[int, float], lanes: np.ndarray,
             allowed: set[int] | None) -> tuple[float, list[int]]:
    """The longest of the shortest paths from a source edge (most lanes first) to any edge, within `allowed`."""
    nodes = [e for e in graph if allowed is None or e in allowed]
    if not nodes:
        return -1.0, []
    sub = {e: {f for f in graph[e] if allowed is None or f in allowed} for e in nodes}
    has_in = {e for outs in sub.values() for e in outs}
    sources = sorted((e for e in sub if e not in has_in), key=lambda e: -lanes[e]) or sorted(sub)
    best: tuple[float, list[int]] = (-1.0, [])
    starts = [e for e in sources if lanes[e] == lanes[sources[0]]]
    if len(starts) > MAX_SOURCES:  # a big net without dead-end sources (a grid): an even sample keeps it fast
        starts = starts[:: -(-len(starts) // MAX_SOURCES)]
    for src in starts:
        dist, prev = {src: length[src]}, {src: -1}
        heap = [(length[src], src)]
        while heap:
            d, e = heapq.heappop(heap)
            if d > dist[e]:
                continue
            for f in sub.get(e, ()):
                nd = d + length[f]
                if nd < dist.get(f, np.inf):
                    dist[f], prev[f] = nd, e
                    heapq.heappush(heap, (nd, f))
        end = max(dist, key=dist.get)
        if dist[end] > best[0]:
            path, e = [], end
            while e != -1:
                path.append(e)
                e = prev[e]
            best = (dist[end], path[::-1])
    return best


MAX_SOURCES = 48  # source edges a route search starts from
PREFERRED_SHARE = 0.5  # a preferred-class path is taken if at least this share of the longest path's length


def _preferred_classes(lm: LaneMap, graph: dict[int, set[int]]) -> list[tuple[str, set[int]]]:
    """Edge classes to try first: motorway-typed edges (OSM highway.motorway*, OpenDRIVE motorway), then the
    fastest edges where speeds differ."""
    tiers = []
    motorway = {e for e in graph if "motorway" in (lm.edge_types[e] if lm.edge_types else "")}
    if motorway:
        tiers.append(("motorway-class edges (edge type contains 'motorway')", motorway))
    speed = np.zeros(len(lm.edge_ids))
    normal = np.flatnonzero(~lm.is_internal)
    np.maximum.at(speed, lm.edge_of[normal], lm.speed_limit[normal])
    top = float(speed.max(initial=0.0))
    fast = {e for e in graph if speed[e] >= top - 0.5}
    if 0 < len(fast) < len(graph):
        tiers.append((f"the fastest edges ({top * 3.6:.0f} km/h)", fast))
    return tiers


def choose_route(lm: LaneMap) -> RouteChoice:
    """The ego's route where none is named: the longest of the shortest paths from a source edge (most lanes
    first) over the lanes the map's vClass may drive, on motorway-class (else the fastest) edges where such a
    path is at least half as long as the longest path over all edges. On a highway: the main carriageway."""
    graph, length = edge_graph(lm), _edge_length(lm)
    lanes = np.bincount(lm.edge_of[~lm.is_internal], minlength=len(lm.edge_ids))
    total, path = _longest(graph, length, lanes, None)
    if not path:
        raise UserError(f"network {lm.net_path} has no road a {lm.vclass} may drive")
    reason = f"the longest {lm.vclass} path"
    for what, edges in _preferred_classes(lm, graph):
        d, p = _longest(graph, length, lanes, edges)
        if p and d >= PREFERRED_SHARE * total:
            total, path, reason = d, p, f"the longest {lm.vclass} path over {what}"
            break
    names = [lm.edge_ids[e] for e in path]
    return RouteChoice(names, total, f"{reason}: {len(names)} edges, {total:.0f} m, from {names[0]} to {names[-1]}")


def main_route(lm: LaneMap) -> list[str]:
    """The edges of `choose_route`."""
    return choose_route(lm).edges


def check_route(lm: LaneMap, edges: list[str]) -> list[str]:
    """A named route, checked: every edge exists for the map's vClass and each one leads to the next."""
    if not edges:
        raise UserError("the route names no edges")
    missing = [e for e in edges if e not in lm.edge_index]
    if missing:
        others = set(lm.other_lanes.edge_ids) if lm.other_lanes is not None else set()
        why = "is not for" if missing[0] in others else "does not exist in the network of"
        raise UserError(f"route edge '{missing[0]}' {why} {lm.vclass} vehicles ({lm.net_path})")
    graph = edge_graph(lm)
    for a, b in zip(edges, edges[1:]):
        if lm.edge_index[b] not in graph.get(lm.edge_index[a], ()):
            raise UserError(f"the route has no {lm.vclass} connection from edge '{a}' to edge '{b}'")
    return list(edges)


RAMP_TYPES = ("_link", "ramp")  # edge types of ramps (OSM highway.motorway_link, OpenDRIVE / generator ramps)


def merges(lm: LaneMap, edges: list[str]) -> list[float]:
    """Where on-ramps join the route (m along it, at the start of the route edge they lead into): an edge off
    the route leads into a route edge after the first, and that edge gains a lane (an acceleration lane) or
    the edge leading in is ramp-typed. Junctions of a grid, which gain no lane, are not merges."""
    graph, (lengths, counts) = edge_graph(lm), edge_sizes(lm, edges)
    on = {lm.edge_index[e] for e in edges}
    types = lm.edge_types or [""] * len(lm.edge_ids)
    out = []
    for k in range(1, len(edges)):
        i = lm.edge_index[edges[k]]
        feeders = [f for f, outs in graph.items() if i in outs and f not in on]
        if feeders and (counts[k] > counts[k - 1] or any(t in types[f] for f in feeders for t in RAMP_TYPES)):
            out.append(float(sum(lengths[:k])))
    return out


def route_lanes(lm: LaneMap, edges: list[str]) -> np.ndarray:
    """Every lane of the route's edges plus the junction lanes that connect consecutive ones."""
    wanted = {lm.edge_ids.index(e) for e in edges}
    normal = [i for i in np.flatnonzero(~lm.is_internal) if int(lm.edge_of[i]) in wanted]
    lanes = set(int(i) for i in normal)
    for i in normal:
        for j in lm.successors[i]:
            chain, ok = [int(j)], False
            while chain and lm.is_internal[chain[-1]]:
                nxt = [int(k) for k in lm.successors[chain[-1]]]
                if not nxt:
                    break
                chain.append(nxt[0])
            if chain and not lm.is_internal[chain[-1]] and int(lm.edge_of[chain[-1]]) in wanted:
                ok = True
            if ok:
                lanes.update(chain)
    return np.array(sorted(lanes), dtype=int)


def edge_sizes(lm: LaneMap, edges: list[str]) -> tuple[list[float], list[int]]:
    """Length (of the longest lane) and lane count of each edge."""
    lanes = [lm.lanes_of(e) for e in edges]
    return [float(lm.length[ln].max()) for ln in lanes], [len(ln) for ln in lanes]


def edge_lane_indices(lm: LaneMap, edges: list[str]) -> list[list[int]]:
    """SUMO lane indices of each edge's lanes the map's vClass may drive (1..n where lane 0 is a bike lane)."""
    return [[int(i) for i in lm.lane_index[lm.lanes_of(e)]] for e in edges]


def lane_sequence(lm: LaneMap, lane: int, allowed: set[int], ahead_m: float = 200.0) -> list[int]:
    """The lanes a vehicle keeping `lane` drives through next, staying on `allowed` lanes.

    Follows successors (straightest first, as LaneMap.route_path); where a lane ends without an
    allowed successor (lane drop, acceleration lane) it moves to the neighbour lane that goes on,
    the way a driver must.
    """
    return walk(lm, lane, ahead_m, allowed=allowed, change_lanes=True, max_lanes=200)


def intended_lanes(lm: LaneMap, visited: np.ndarray, allowed: np.ndarray, ahead_m: float = 200.0) -> np.ndarray:
    """A lane-level route: the lanes visited (in order, -1 ignored) and the sequence kept after the last.

    Recorded data names the lanes the vehicle will pass through; the closed loop names the ego's
    current lane (keep lane) or a target lane (lane change), so the route input carries the intention.
    """
    allowed_set = set(int(i) for i in allowed)
    lanes: list[int] = []
    for ln in (int(v) for v in visited):
        if ln >= 0 and (not lanes or lanes[-1] != ln):
            lanes.append(ln)
    if not lanes:
        return np.asarray(allowed, dtype=int)
    allowed_set.update(lanes)
    out = dict.fromkeys(lanes + lane_sequence(lm, lanes[-1], allowed_set, ahead_m))
    return np.array(list(out), dtype=int)


def _reachable(graph: dict[int, set[int]], src: int) -> set[int]:
    seen, stack = {src}, [src]
    while stack:
        for f in graph.get(stack.pop(), ()):
            if f not in seen:
                seen.add(f)
                stack.append(f)
    return seen


def side_flows(lm: LaneMap, main: list[str], vph: float, rng: np.random.Generator) -> list[tuple[list[str], float]]:
    """Flows (edges, vehicles/hour) from every other source edge and towards every other sink edge
    (ramps, grid fringes), so merging and crossing traffic exists beside the main route."""
    graph = edge_graph(lm)
    has_in = {e for outs in graph.values() for e in outs}
    sources = [e for e in graph if e not in has_in]
    sinks = [e for e in graph if not graph[e]]
    first, last = lm.edge_ids.index(main[0]), lm.edge_ids.index(main[-1])
    flows = []
    for src in sources:
        reach = _reachable(graph, src)
        targets = [s for s in sinks if s in reach and s != src]
        if src == first:
            targets = [s for s in targets if s != last]
        elif last in reach:
            targets = [last] + [s for s in targets if s != last][:2]
        for dst in targets[:3]:
            flows.append(([lm.edge_ids[src], lm.edge_ids[dst]], vph * rng.uniform(0.3, 1.0)))
    return flows


def first_route_signal(lm: LaneMap, edges: list[str], start: str, lane_index: int) -> tuple[str, int] | None:
    """The first traffic light the route meets from edge `start` on: (light id, link index) of the connection
    from the route's approach lane nearest SUMO index `lane_index` onto its next edge; None when no light
    controls a turn of the route."""
    links = lm.signals
    for k in range(edges.index(start), len(edges) - 1):
        nxt = lm.edge_index[edges[k + 1]]
        rows = []
        for r in range(len(links)):
            if lm.edge_ids[lm.edge_of[links.approach[r]]] != edges[k]:
                continue
            lane = int(links.lane[r])
            while lm.is_internal[lane] and len(lm.successors[lane]):
                lane = int(lm.successors[lane][0])
            if lm.edge_of[lane] == nxt:
                rows.append(r)
        if rows:
            r = min(rows, key=lambda r: abs(int(lm.lane_index[links.approach[r]]) - lane_index))
            return links.tls[r], int(links.link[r])
    return None


VEHICLE_TAGS = ("vehicle", "trip", "flow")  # what SUMO inserts as a vehicle from a route file
EDGE_LISTS = {"route": ("edges",), "trip": ("from", "to", "via"), "flow": ("from", "to", "via"),
              "vehicle": ("from", "to", "via"), "walk": ("edges", "from", "to"), "ride": ("from", "to"),
              "personTrip": ("from", "to"), "stop": ("edge",)}


def check_route_files(routes: str, lm: LaneMap, what: str = "--routes") -> None:
    """The user's route files (comma-joined paths, as networks.sumocfg.check_routes returns them) against the
    network they will run on, before SUMO starts: every edge and stop lane they name is the network's, and
    together they define at least one vehicle. SUMO itself would say 'The route can not be build.' of the
    network instead, or run a background of nobody; here it is one line naming the file and the edge."""
    import xml.etree.ElementTree as ET  # noqa: PLC0415

    from .files import reading  # noqa: PLC0415

    edges = set(lm.edge_ids) | set(lm.other_lanes.edge_ids if lm.other_lanes is not None else ())
    lanes = set(lm.lane_ids) | set(lm.other_lanes.lane_ids if lm.other_lanes is not None else ())
    files = [f for f in routes.split(",") if f]
    vehicles = 0
    for name in files:
        with reading(name, f"{what} file"):
            for _event, el in ET.iterparse(name):
                tag = el.tag
                vehicles += tag in VEHICLE_TAGS
                for attr in EDGE_LISTS.get(tag, ()):
                    for edge in (el.get(attr) or "").split():
                        if edge not in edges:
                            raise UserError(f"{what} file {name}: <{tag}{_id(el)}> {attr} names edge {edge!r}, "
                                            f"which the network {lm.net_path} does not have")
                lane = el.get("lane") if tag == "stop" else None
                if lane and lane not in lanes:
                    raise UserError(f"{what} file {name}: <stop{_id(el)}> names lane {lane!r}, which the network "
                                    f"{lm.net_path} does not have")
                if tag in VEHICLE_TAGS or tag in ("person", "personFlow", "container", "routeDistribution"):
                    el.clear()  # streamed: a day of demand need not fit in memory
    if not vehicles:
        named = files[0] if len(files) == 1 else f"{', '.join(files)} (together)"
        raise UserError(f"{what} file {named} defines no vehicles (no <vehicle>, <trip> or <flow>): the background "
                        "would be empty; give a route file with demand, or leave the flag out for generated traffic")


def _id(el) -> str:
    return f' id="{el.get("id")}"' if el.get("id") else ""
