"""Adversary at-fault collisions: did the adversary cause a crash a fair test would not contain?

A stress run is only a fair test of the ego when the adversary's collisions are ones the ego could have
prevented. The adversary (the agent with role ROLE_ADVERSARY; none -> not at fault) is checked with its
oriented box against every other agent every frame; each pair counts once, at its first overlap.

Definition (the nuPlan rules of nuplan-devkit's nuplan/planning/metrics/utils/collision_utils.py,
`classify_collision`, applied from two viewpoints):
  * with the ego: at fault iff the adversary came from behind, seen from the ego - its box centre more than
    150 deg off the ego heading from the ego's rear axle (nuPlan "active-rear"). The ego's speed does not
    matter here, so rear-ending a stopped ego counts too. Side-swipes while cutting in and crashes into the
    adversary's side or rear are the intended test, not adversary faults.
  * with any other agent: classified from the adversary's viewpoint (the adversary in the ego's place,
    its rear axle at the nuPlan ego's centre offset scaled by its length): at fault for "stopped-track"
    (the other agent at <= 0.05 m/s) and "active-front" (the adversary's front edge hits it); not for
    "stopped-adversary" (nuPlan's stopped-ego), "active-rear" or "active-lateral".
  * `released`: the frame at which SUMO takes the vehicle back (the stress adversary hands it back once the
    test is decided or out of the model's view); collisions with other agents that begin after it are listed
    with `driver = "sumo"` and never at fault - SUMO's traffic, not the model's driving. The ego collision
    is always judged.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely

from sumo_bridge.runlog import ROLE_ADVERSARY, ROLE_BACKGROUND, ROLE_EGO, RunLog

from ._common import ToDict, all_corners, bearings_from_rear_axle, overlaps, wrap_angle
from .collisions import AT_FAULT_TYPES, BEHIND_ANGLE, classify_collision

_ROLE_NAMES = {ROLE_EGO: "ego", ROLE_ADVERSARY: "adversary", ROLE_BACKGROUND: "background"}


@dataclass
class AdversaryCollisionResult(ToDict):
    at_fault: bool
    collisions: list[dict] = field(default_factory=list)
    adversary: str | None = None

    def to_dict(self) -> dict:
        d = super().to_dict()
        d["num_collisions"] = len(self.collisions)
        d["num_at_fault"] = sum(bool(c["at_fault"]) for c in self.collisions)
        return d


def adversary_index(log: RunLog) -> int | None:
    """Column of the adversary (the first one if several), None when the run has none."""
    idx = np.flatnonzero(log.role == ROLE_ADVERSARY)
    return int(idx[0]) if idx.size else None


def _bearings_from(log: RunLog, a: int) -> np.ndarray:
    """[T, N] angle of each agent's centre seen from agent a's rear axle, relative to a's heading."""
    offset = log.ego_params.center_offset * float(log.length[a]) / log.ego_params.length
    h = log.heading[:, a]
    rx, ry = log.x[:, a] - offset * np.cos(h), log.y[:, a] - offset * np.sin(h)
    with np.errstate(invalid="ignore"):
        return wrap_angle(np.arctan2(log.y - ry[:, None], log.x - rx[:, None]) - h[:, None])


def _front_hits(corners: np.ndarray, t: int, a: int, j: int) -> bool:
    """Does agent a's front edge (front-left to front-right corner) intersect agent j's box at frame t?"""
    return bool(shapely.intersects(shapely.LineString(corners[t, a][[0, 3]]), shapely.Polygon(corners[t, j])))


def adversary_collisions(log: RunLog, released: int | None = None) -> AdversaryCollisionResult:
    """The adversary's collisions, each classified and marked at fault per the module docstring."""
    a = adversary_index(log)
    if a is None:
        return AdversaryCollisionResult(at_fault=False, collisions=[], adversary=None)
    e = log.ego_index
    corners = all_corners(log)
    ov = overlaps(log, a, corners)
    first = np.where(ov.any(0), ov.argmax(0), -1)
    adv_bearing = _bearings_from(log, a)
    ego_bearing = bearings_from_rear_axle(log)
    out = []
    for j in np.argsort(np.where(first >= 0, first, np.iinfo(int).max), kind="stable"):
        t = int(first[j])
        if t < 0:
            continue
        va, vj = float(log.speed[t, a]), float(log.speed[t, j])
        adv_kind = classify_collision(va, vj, False, adv_bearing[t, j], _front_hits(corners, t, a, j))
        adv_kind = "stopped-adversary" if adv_kind == "stopped-ego" else adv_kind
        c = {"track_id": str(log.agent_ids[j]), "track_index": int(j),
             "role": _ROLE_NAMES.get(int(log.role[j]), str(log.role[j])), "frame": t, "t": float(log.t[t]),
             "adversary_view_type": adv_kind, "ego_view_type": None, "adversary_speed": va, "track_speed": vj}
        if j == e:
            b = float(ego_bearing[t, a])
            c["ego_view_type"] = classify_collision(vj, va, False, b, _front_hits(corners, t, e, a))
            c.update(view="ego", type="active-rear" if abs(b) > BEHIND_ANGLE else c["ego_view_type"],
                     bearing_deg=float(np.degrees(b)), at_fault=bool(abs(b) > BEHIND_ANGLE))
        else:
            c.update(view="adversary", type=adv_kind, bearing_deg=float(np.degrees(adv_bearing[t, j])),
                     at_fault=adv_kind in AT_FAULT_TYPES)
        c["driver"] = "sumo" if released is not None and t > released and j != e else "model"
        c["at_fault"] = bool(c["at_fault"]) and c["driver"] == "model"
        out.append(c)
    return AdversaryCollisionResult(at_fault=any(c["at_fault"] for c in out), collisions=out,
                                    adversary=str(log.agent_ids[a]))
