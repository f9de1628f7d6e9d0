"""Routes over a network's edge graph, derived from LaneMap's lane connections."""
from __future__ import annotations

import heapq

import numpy as np

from .errors import UserError
from .lanemap import LaneMap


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
