"""The nuPlan closed-loop score of one run (nuplan-devkit, nuplan/planning/metrics/):

    score = [no_at_fault_collisions x drivable_area x making_progress x driving_direction]
            x (5 progress + 5 ttc + 4 speed_limit + 2 comfort) / 16

Red-light crossings are reported beside the score (`red_light`), never in it: nuPlan's score has none.
"""
from __future__ import annotations

import numpy as np

from sumo_bridge.metric_core import MULTIPLIERS, WEIGHTS
from sumo_bridge.metric_core import combine as _combine
from sumo_bridge.runlog import RunLog

from ._common import ego_overlaps, jsonable
from .collisions import no_at_fault_collisions
from .comfort import comfort
from .drivable_area import drivable_area_compliance
from .driving_direction import driving_direction_compliance
from .occupancy import ego_occupancy
from .progress import ego_progress_along_expert
from .red_light import red_light_crossings
from .speed_limit import speed_limit_compliance
from .ttc import ttc_within_bound

def combine(multipliers: dict[str, float], weighted: dict[str, float]) -> float:
    """The weighted score from the four multipliers and the four weighted metrics' values."""
    return float(_combine({k: multipliers[k] for k in MULTIPLIERS}, weighted))


def score_run(log: RunLog, lanemap, expert_xy: np.ndarray | None, *, static: np.ndarray | None = None) -> dict:
    """Every metric of one run, JSON-serialisable.

    `expert_xy`: [T', 2] box centres of the expert ego (SUMO driving it in the nominal scene); None
    when unknown (progress then 1, flagged `expert_available: false`). `static`: [N] bool static objects.
    """
    e = log.ego_index
    occ = ego_occupancy(log, lanemap)
    ov = ego_overlaps(log)
    col = no_at_fault_collisions(log, lanemap, occupancy=occ, static=static, overlaps=ov)
    da = drivable_area_compliance(log, lanemap)
    dd = driving_direction_compliance(log, lanemap)
    ok = np.isfinite(log.x[:, e]) & np.isfinite(log.y[:, e])
    prog = ego_progress_along_expert(np.stack([log.x[ok, e], log.y[ok, e]], -1), expert_xy)
    ttc = ttc_within_bound(log, lanemap, occupancy=occ, overlaps=ov, collisions=col)
    spd = speed_limit_compliance(log, lanemap, occupancy=occ)
    cmf = comfort(log)
    multipliers = {
        "no_at_fault_collisions": col.value,
        "drivable_area": da.value,
        "making_progress": prog.making_progress,
        "driving_direction": dd.value,
    }
    weighted = {"progress": prog.value, "ttc": ttc.value, "speed_limit": spd.value, "comfort": cmf.value}
    return jsonable({
        "score": combine(multipliers, weighted),
        "multipliers": multipliers,
        "weighted": weighted,
        "weights": WEIGHTS,
        "metrics": {
            "no_at_fault_collisions": col.to_dict(),
            "drivable_area": da.to_dict(),
            "driving_direction": dd.to_dict(),
            "progress": prog.to_dict(),
            "ttc": ttc.to_dict(),
            "speed_limit": spd.to_dict(),
            "comfort": cmf.to_dict(),
        },
        "min_ttc": ttc.min_ttc,
        "at_fault_collisions": [
            {"track_id": c.track_id, "type": c.type, "frame": c.frame, "t": c.t, "role": c.role} for c in col.at_fault
        ],
        "collisions": [c.to_dict() for c in col.collisions],
        "ego_progress_m": prog.ego_progress_m,
        "expert_progress_m": prog.expert_progress_m,
        "ego_straddling_frames": int(occ.straddling.sum()),
        "red_light": red_light_crossings(log, lanemap).to_dict(),
    })
