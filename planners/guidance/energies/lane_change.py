"""Lane change (cut-in): the adversary's squared lateral deviation from the ego lane centreline.

delta_lat(k) is the signed Frenet offset of the adversary from the ego lane's centreline polyline (built
from the SUMO network around the ego-anchor frame; on a straight road it is p_y(k) - c_lat(k) exactly,
on a curve it follows the lane). One-shot trigger: active from the first update at which the adversary's
longitudinal distance to the ego in the ego-anchor frame is at most `trigger_distance`.

`ramp_s` > 0 weights waypoint k by smoothstep(t_k / ramp_s): the paper's sum pulls the first
waypoints as hard as the last, which asks for a lateral jump in 0.1 s that no tracked vehicle can
drive; the ramp lets the manoeuvre take about ramp_s seconds. 0 (default) is the paper's uniform sum.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import torch

from ..geometry import LineTensors, project
from .base import OneShot, GuidanceScene, Triggered, longitudinal_gap


def lateral_deviation(pos: torch.Tensor, lane: LineTensors) -> torch.Tensor:
    """Signed offsets [...] of positions [..., 2] from one lane polyline (ends run on straight)."""
    return project(lane, pos, extend=True)[1][..., 0]


@functools.lru_cache(maxsize=32)
def ramp_weights(steps: int, dt: float, ramp_s: float, dtype=torch.float32) -> torch.Tensor:
    """[T] smoothstep(t_k / ramp_s) for t_k = (k + 1) dt; all ones when ramp_s <= 0. Cached (read only): the
    same few weights at every guided step."""
    if ramp_s <= 0:
        return torch.ones(steps, dtype=dtype)
    u = torch.clamp(torch.arange(1, steps + 1, dtype=dtype) * dt / ramp_s, 0.0, 1.0)
    return u * u * (3 - 2 * u)


def lane_change_energy(pos: torch.Tensor, lane: LineTensors, weights: torch.Tensor | None = None) -> torch.Tensor:
    """(1/tau) sum_k w_k delta_lat(k)^2 for positions [B, T, 2] (w = 1: the paper's energy)."""
    sq = lateral_deviation(pos, lane) ** 2
    return (sq if weights is None else sq * weights).mean(-1)


@dataclass
class LaneChange(Triggered):
    agent: int
    trigger_distance: float = 30.0
    always: bool = False
    ramp_s: float = 0.0

    def __post_init__(self) -> None:
        self.trigger = OneShot(self.always)

    def update(self, scene: GuidanceScene) -> None:
        self.trigger.check(abs(longitudinal_gap(scene, self.agent)) <= self.trigger_distance)

    def reset(self) -> None:
        self.trigger = OneShot(self.always)

    def __call__(self, traj: torch.Tensor, scene: GuidanceScene) -> torch.Tensor:
        if not self.active:
            return traj.new_zeros(traj.shape[0])
        lane = scene.require_map("lane_change").ego_lane
        w = ramp_weights(traj.shape[2], scene.dt, self.ramp_s, traj.dtype) if self.ramp_s > 0 else None
        return lane_change_energy(traj[:, self.agent, :, :2], lane, w)
