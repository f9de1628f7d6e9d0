"""Time to collision within bound (weighted): 0 if TTC <= 0.95 s at any frame, else 1.

At every frame the ego and the relevant tracks are projected at constant velocity along their headings in
0.1 s steps, `np.arange(0.1, 3.0, 0.1)` as nuplan-devkit does: 0.1 ... 2.9 s, the horizon's end itself
(3.0 s) is not tested. TTC is the first projected time their boxes overlap (inf if none). Relevant tracks:
ahead (centre within 30 deg of the ego heading, seen from the rear axle) and, when the ego straddles lanes
or is on a junction lane, every track not behind (within 150 deg). Tracks that already overlapped the ego
(at or before the frame) are left out of the projection. A stopped ego (|v| <= 5e-3 m/s) has infinite TTC.
At the frame of every at-fault collision (the track's first overlap, classified by `collisions.py`) TTC is
0, as in the devkit: an at-fault collision fails TTC-within-bound even without an earlier low TTC.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sumo_bridge.metric_core import AHEAD_ANGLE, BEHIND_ANGLE, STOPPED_EGO, TTC_BOUND, pair_ttc  # noqa: F401
from sumo_bridge.metric_core import TTC_HORIZON as HORIZON
from sumo_bridge.metric_core import TTC_STEP as STEP
from sumo_bridge.metric_core import overlap_elementwise as _overlap_elementwise  # noqa: F401
from sumo_bridge.metric_core import projection_times, relevant_tracks  # noqa: F401
from sumo_bridge.runlog import RunLog

from ._common import ToDict, agent_valid, bearings_from_rear_axle, ego_overlaps, ego_valid
from .collisions import CollisionResult, no_at_fault_collisions
from .occupancy import EgoOccupancy, ego_occupancy


@dataclass
class TTCResult(ToDict):
    value: float
    min_ttc: float  # s, inf if no projected collision
    min_ttc_frame: int | None
    min_ttc_track_id: str | None
    first_fail_frame: int | None
    ttc: np.ndarray  # [T] per-frame TTC (inf: none); JSON: null

    def to_dict(self) -> dict:
        d = super().to_dict()
        del d["ttc"]  # per-frame series stays in the object; the summary goes to reports
        return d


def time_to_collision(log: RunLog, lanemap=None, *, occupancy: EgoOccupancy | None = None,
                      overlaps: np.ndarray | None = None, collisions: CollisionResult | None = None,
                      static: np.ndarray | None = None, horizon: float = HORIZON,
                      step: float = STEP) -> tuple[np.ndarray, np.ndarray]:
    """([T] TTC per frame, inf where none within the horizon, 0 at at-fault collisions; [T] index of the
    track giving it, -1 none). `collisions`: precomputed `no_at_fault_collisions` of the same log and
    occupancy (else computed here, with `static`)."""
    if occupancy is None:
        occupancy = ego_occupancy(log, lanemap) if lanemap is not None else EgoOccupancy.in_lane_everywhere(log.num_steps)
    ov = ego_overlaps(log) if overlaps is None else overlaps
    if collisions is None:
        collisions = no_at_fault_collisions(log, occupancy=occupancy, static=static, overlaps=ov)
    ttc, track = _projected_ttc(log, occupancy, ov, horizon, step)
    # TTC 0 at each at-fault collision's frame (two on one frame: the lower track index is named)
    for c in sorted(collisions.at_fault, key=lambda c: (c.frame, c.track_index)):
        if ttc[c.frame] != 0.0:
            ttc[c.frame], track[c.frame] = 0.0, c.track_index
    return ttc, track


def _projected_ttc(log: RunLog, occupancy: EgoOccupancy, ov: np.ndarray, horizon: float,
                   step: float) -> tuple[np.ndarray, np.ndarray]:
    """The constant-velocity projection part of `time_to_collision`."""
    T, N = log.x.shape
    e = log.ego_index
    collided = np.cumsum(ov, axis=0) > 0  # overlapped at or before frame t
    wide = occupancy.straddling | occupancy.on_internal
    cand = relevant_tracks(bearings_from_rear_axle(log), wide) & agent_valid(log) & ~collided
    cand[:, e] = False
    cand &= (ego_valid(log) & (np.abs(np.nan_to_num(log.speed[:, e])) > STOPPED_EGO))[:, None]
    ttc = np.full(T, np.inf)
    track = np.full(T, -1)
    ti, tj = np.nonzero(cand)
    if len(ti) == 0:
        return ttc, track
    tau = projection_times(horizon, step)  # [K]
    if len(tau) == 0:
        return ttc, track
    speed = np.nan_to_num(log.speed)
    first = pair_ttc((log.x[ti, e], log.y[ti, e], log.heading[ti, e], speed[ti, e], log.length[e], log.width[e]),
                     (log.x[ti, tj], log.y[ti, tj], log.heading[ti, tj], speed[ti, tj], log.length[tj], log.width[tj]),
                     tau)
    # per frame: the earliest hit (ties: the lowest track index)
    hit = np.isfinite(first)
    order = np.lexsort((tj[hit], first[hit], ti[hit]))
    th, jh, sh = ti[hit][order], tj[hit][order], first[hit][order]
    lead = np.r_[True, th[1:] != th[:-1]] if len(th) else np.zeros(0, bool)
    ttc[th[lead]] = sh[lead]
    track[th[lead]] = jh[lead]
    return ttc, track


def ttc_within_bound(log: RunLog, lanemap=None, *, occupancy: EgoOccupancy | None = None,
                     overlaps: np.ndarray | None = None, collisions: CollisionResult | None = None,
                     static: np.ndarray | None = None, bound: float = TTC_BOUND) -> TTCResult:
    ttc, track = time_to_collision(log, lanemap, occupancy=occupancy, overlaps=overlaps, collisions=collisions,
                                   static=static)
    bad = np.flatnonzero(ttc <= bound + 1e-9)
    i = int(np.argmin(ttc)) if np.isfinite(ttc).any() else None
    return TTCResult(
        value=0.0 if len(bad) else 1.0,
        min_ttc=float(ttc.min(initial=np.inf)),
        min_ttc_frame=i,
        min_ttc_track_id=str(log.agent_ids[track[i]]) if i is not None else None,
        first_fail_frame=int(bad[0]) if len(bad) else None,
        ttc=ttc,
    )
