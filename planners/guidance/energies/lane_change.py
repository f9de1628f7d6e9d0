"""Lane change (cut-in): the adversary's squared lateral deviation from the ego lane centreline.

delta_lat(k) is the signed Frenet offset of the adversary from the ego lane's centreline polyline (built
from the SUMO network around the ego-anchor frame; on a straight road it is p_y(k) - c_lat(k) exactly,
on a curve it follows the lane). One-shot trigger: active from the first update at which the adversary's
longitudinal distance to the ego in the ego-anchor frame is at most `trigger_distance`.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from ..geometry import Polylines, project
from .base import OneShot, Scene, Triggered, longitudinal_gap


def lateral_deviation(pos: torch.Tensor, lane: Polylines) -> torch.Tensor:
    """Signed offsets [...] of positions [..., 2] from one lane polyline (ends run on straight)."""
    return project(lane, pos, extend=True)[1][..., 0]


def lane_change_energy(pos: torch.Tensor, lane: Polylines) -> torch.Tensor:
    """(1/tau) sum_k delta_lat(k)^2 for positions [B, T, 2]."""
    return (lateral_deviation(pos, lane) ** 2).mean(-1)


@dataclass
class LaneChange(Triggered):
    agent: int
    trigger_distance: float = 30.0
    always: bool = False

    def __post_init__(self) -> None:
        self.trigger = OneShot(self.always)

    def update(self, scene: Scene) -> None:
        self.trigger.check(abs(longitudinal_gap(scene, self.agent)) <= self.trigger_distance)

    def reset(self) -> None:
        self.trigger = OneShot(self.always)

    def __call__(self, traj: torch.Tensor, scene: Scene) -> torch.Tensor:
        if not self.active:
            return traj.new_zeros(traj.shape[0])
        lane = scene.require_map("lane_change").ego_lane
        return lane_change_energy(traj[:, self.agent, :, :2], lane)
