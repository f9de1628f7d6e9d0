"""Where the ego is on the lane graph each frame: its lane, whether its footprint lies in one lane (or
lanes connected to it along the road), whether it is on a junction (internal) lane.

Collisions (lateral at-fault rule), TTC (which tracks count) and speed limit read this one answer.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sumo_bridge.metric_core import connected_lanes, in_one_lane  # noqa: F401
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
    corners = ego_corners(log)  # [T, 4, 2]
    is_internal = np.asarray(lanemap.is_internal, bool)
    on_internal = np.where(lanes >= 0, is_internal[np.maximum(lanes, 0)], False)
    in_one = in_one_lane(lanemap, lanes, corners)
    return EgoOccupancy(lane=lanes, in_one_lane=in_one, on_internal=on_internal)
