"""Routes over a network's edge graph, derived from LaneMap's lane connections."""
from __future__ import annotations

import heapq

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


def main_route(lm: LaneMap) -> list[str]:
    """The longest of the shortest paths from a source edge (most lanes first) to a sink edge.

    On a highway this is the main carriageway from its first to its last edge.
    """
    graph, length = edge_graph(lm), _edge_length(lm)
    has_in = {e for outs in graph.values() for e in outs}
    lanes = np.bincount(lm.edge_of[~lm.is_internal], minlength=len(lm.edge_ids))
    sources = sorted((e for e in graph if e not in has_in), key=lambda e: -lanes[e]) or sorted(graph)
    best: tuple[float, list[int]] = (-1.0, [])
    for src in [e for e in sources if lanes[e] == lanes[sources[0]]]:
        dist, prev = {src: length[src]}, {src: -1}
        heap = [(length[src], src)]
        while heap:
            d, e = heapq.heappop(heap)
            if d > dist[e]:
                continue
            for f in graph.get(e, ()):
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
    if not best[1]:
        raise UserError("the network has no drivable edges")
    return [lm.edge_ids[e] for e in best[1]]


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
