"""No at-fault collisions (multiplier): each track counts once, at its first overlap with the ego.

Classification (nuplan-devkit, nuplan/planning/metrics/utils/collision_utils.py), first rule that applies:
  stopped-ego     ego speed <= 0.05 m/s
  stopped-track   track static or speed <= 0.05 m/s
  active-rear     track centre more than 150 deg off the ego heading, seen from the ego rear axle
  active-front    the ego's front edge intersects the track's box
  active-lateral  otherwise
At fault: stopped-track and active-front always; active-lateral only when the ego is not inside one lane
(or lanes connected to it) at that frame. Value: 1 if none at fault; 0 if any vehicle at fault; static
objects at fault cost 0.5 each (floored at 0).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sumo_bridge.metric_core import AT_FAULT_TYPES, BEHIND_ANGLE, front_hits  # noqa: F401 (re-exported)
from sumo_bridge.metric_core import classify_collision, is_at_fault
from sumo_bridge.runlog import ROLE_ADVERSARY, ROLE_BACKGROUND, ROLE_EGO, RunLog

from ._common import ToDict, all_corners, bearings_from_rear_axle, ego_overlaps, first_overlap_frames
from .occupancy import EgoOccupancy, ego_occupancy

_ROLE_NAMES = {ROLE_EGO: "ego", ROLE_ADVERSARY: "adversary", ROLE_BACKGROUND: "background"}


@dataclass
class Collision(ToDict):
    track_id: str
    track_index: int
    role: str
    frame: int
    t: float
    type: str
    at_fault: bool
    static: bool
    ego_speed: float
    track_speed: float
    ego_in_one_lane: bool


@dataclass
class CollisionResult(ToDict):
    value: float
    collisions: list[Collision] = field(default_factory=list)

    @property
    def at_fault(self) -> list[Collision]:
        return [c for c in self.collisions if c.at_fault]

    def to_dict(self) -> dict:
        d = super().to_dict()
        d["num_collisions"] = len(self.collisions)
        d["num_at_fault"] = len(self.at_fault)
        d["first_at_fault_frame"] = min((c.frame for c in self.at_fault), default=None)
        return d


def no_at_fault_collisions(log: RunLog, lanemap=None, *, occupancy: EgoOccupancy | None = None,
                           static: np.ndarray | None = None, overlaps: np.ndarray | None = None) -> CollisionResult:
    """Score the run's collisions. `occupancy` overrides the lane test (else computed from `lanemap`;
    with neither, the ego counts as inside its lane). `static`: [N] bool, static objects (none in run
    logs yet). `overlaps`: precomputed `ego_overlaps(log)`."""
    if occupancy is None:
        occupancy = ego_occupancy(log, lanemap) if lanemap is not None else EgoOccupancy.in_lane_everywhere(log.num_steps)
    N = len(log.agent_ids)
    static = np.zeros(N, bool) if static is None else np.asarray(static, bool)
    ov = ego_overlaps(log) if overlaps is None else overlaps
    first = first_overlap_frames(log, ov)
    e = log.ego_index
    corners = all_corners(log)
    bearing = bearings_from_rear_axle(log)
    collisions = []
    for j in np.argsort(np.where(first >= 0, first, np.iinfo(int).max), kind="stable"):
        t = int(first[j])
        if t < 0 or j == e:
            continue
        hits = front_hits(corners[t, e], corners[t, j])
        kind = classify_collision(log.speed[t, e], log.speed[t, j], static[j], bearing[t, j], hits)
        in_lane = bool(occupancy.in_one_lane[t])
        collisions.append(Collision(
            track_id=str(log.agent_ids[j]), track_index=int(j), role=_ROLE_NAMES.get(int(log.role[j]), str(log.role[j])),
            frame=t, t=float(log.t[t]), type=kind, at_fault=is_at_fault(kind, in_lane), static=bool(static[j]),
            ego_speed=float(log.speed[t, e]), track_speed=float(log.speed[t, j]), ego_in_one_lane=in_lane,
        ))
    at_fault = [c for c in collisions if c.at_fault]
    if any(not c.static for c in at_fault):
        value = 0.0
    else:
        value = max(0.0, 1.0 - 0.5 * len(at_fault))
    return CollisionResult(value=value, collisions=collisions)
