"""Combined cut-in and braking, in either order, switched by the distance threshold d_comb.

"brake_then_cut_in": a lead too far ahead first brakes until its longitudinal gap to the ego (ego-anchor
frame) is at most d_comb, then cuts in. "cut_in_then_brake": the adversary cuts in until its lateral
offset from the ego lane centreline is at most d_comb, then brakes in the ego lane. Defaults: 15 m and 0.5 m.
"""
from __future__ import annotations

import torch

from ..composition import Sequence
from .base import GuidanceScene, longitudinal_gap
from .braking import Braking
from .lane_change import LaneChange, lateral_deviation

ORDERS = ("brake_then_cut_in", "cut_in_then_brake")


def lateral_to_ego_lane(scene: GuidanceScene, agent: int) -> float:
    lane = scene.require_map("combined").ego_lane
    with torch.no_grad():
        return float(lateral_deviation(scene.current[agent, :2].to(lane.points.dtype), lane))


def combined(agent: int, order: str = "brake_then_cut_in", d_comb: float | None = None, decel: float = 3.0,
             v_min: float = 2.0, keep_in_lane: float = 1.0, ramp_s: float = 0.0, plan_dt: float = 0.1,
             hold: bool = False, jerk: float = 0.0, drop: float = 0.0) -> Sequence:
    cut = LaneChange(agent, always=True, ramp_s=ramp_s)
    brake = Braking(agent, decel=decel, v_min=v_min, keep_in_lane=keep_in_lane, always=True, plan_dt=plan_dt,
                    hold=hold, jerk=jerk, drop=drop)
    if order == "brake_then_cut_in":
        d_comb = 15.0 if d_comb is None else d_comb
        return Sequence([brake, cut], [lambda s: abs(longitudinal_gap(s, agent)) <= d_comb])
    if order == "cut_in_then_brake":
        d_comb = 0.5 if d_comb is None else d_comb
        return Sequence([cut, brake], [lambda s: abs(lateral_to_ego_lane(s, agent)) <= d_comb])
    raise ValueError(f"combined order {order!r}: one of {', '.join(ORDERS)}")
