"""Where the ego is on the lane graph each frame: its lane, whether its footprint lies in one lane (or
lanes connected to it along the road), whether it is on a junction (internal) lane.

Collisions (lateral at-fault rule), TTC (which tracks count) and speed limit read this one answer.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sumo_bridge.runlog import RunLog

from ._common import ToDict, ego_corners, ego_valid


@dataclass
class EgoOccupancy(ToDict):
    lane: np.ndarray  # [T] int lane index of the ego's box centre (-1 none)
    in_one_lane: np.ndarray  # [T] bool every footprint corner inside the lane or lanes connected to it
    on_internal: np.ndarray  # [T] bool the lane is a junction (internal/connector) lane

    @classmethod
    def in_lane_everywhere(cls, num_steps: int) -> "EgoOccupancy":
        """No map: assume the ego is always inside one ordinary lane (for geometry-free use and tests)."""
        return cls(np.zeros(num_steps, int), np.ones(num_steps, bool), np.zeros(num_steps, bool))

    @property
    def straddling(self) -> np.ndarray:
        return ~self.in_one_lane


def connected_lanes(lanemap, lane: int, hops: int = 2) -> set[int]:
    """The lane plus its successors and predecessors up to `hops` links away (not its side neighbours)."""
    out, frontier = {int(lane)}, {int(lane)}
    for _ in range(hops):
        nxt = set()
        for l in frontier:
            nxt.update(int(v) for v in lanemap.successors[l])
            nxt.update(int(v) for v in lanemap.predecessors[l])
        frontier = nxt - out
        out |= nxt
    return out


def match_ego_lanes(log: RunLog, lanemap, use_heading: bool = True) -> np.ndarray:
    """[T] lane of the ego's box centre each frame (-1 where none / ego absent)."""
    e = log.ego_index
    ok = ego_valid(log)
    lanes = np.full(log.num_steps, -1, int)
    if ok.any():
        xy = np.stack([log.x[ok, e], log.y[ok, e]], -1)
        lanes[ok] = np.asarray(lanemap.match(xy, log.heading[ok, e] if use_heading else None), int)
    return lanes


def ego_occupancy(log: RunLog, lanemap) -> EgoOccupancy:
    lanes = match_ego_lanes(log, lanemap)
    T = log.num_steps
    corners = ego_corners(log)  # [T, 4, 2]
    is_internal = np.asarray(lanemap.is_internal, bool)
    on_internal = np.where(lanes >= 0, is_internal[np.maximum(lanes, 0)], False)
    # Pairs (frame, corner, candidate lane): a corner is inside if any candidate lane contains it.
    cache: dict[int, np.ndarray] = {}
    rows, corner_idx, cand = [], [], []
    for t in np.flatnonzero(lanes >= 0):
        L = int(lanes[t])
        if L not in cache:
            cache[L] = np.fromiter(connected_lanes(lanemap, L), int)
        c = cache[L]
        for k in range(4):
            rows.append(np.full(len(c), t))
            corner_idx.append(np.full(len(c), k))
            cand.append(c)
    in_one = np.zeros(T, bool)
    if rows:
        rows, corner_idx, cand = map(np.concatenate, (rows, corner_idx, cand))
        inside = np.asarray(lanemap.contains(corners[rows, corner_idx], cand), bool)
        corner_in = np.zeros((T, 4), bool)
        np.logical_or.at(corner_in, (rows, corner_idx), inside)
        in_one = corner_in.all(1)
    return EgoOccupancy(lane=lanes, in_one_lane=in_one, on_internal=on_internal)
