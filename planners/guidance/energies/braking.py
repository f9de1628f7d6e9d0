"""Lead-vehicle braking: penalise progress beyond a braking profile, with a keep-in-lane companion.

s(k) = (p(k) - p(0)) . h0 along the adversary's current heading; s*(k) = sum_{j<=k} v*(j) dt with
v*(j) = max(v_min, v* - decel j dt), i.e. the paper's s*(k) = k v* dt with v* lowered at the set
deceleration down to the minimum speed, resolved inside the horizon. Across replanning steps the
latched v* itself drops by decel * plan_dt per update, so the profile continues where the last plan was.
Only progress *beyond* the profile is penalised (relu), so the energy never pushes a slower vehicle on.
`hold = true` penalises falling behind it too: the vehicle follows the profile and then holds v_min. The
model's own prior, after a hard brake, is to brake on to a stop (SUMO vehicles that brake hard mostly stop in
a jam), which keeps a stress adversary decelerating for most of a scene; holding v_min bounds the braking to
(v* - v_min) / decel seconds.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import torch

from ..geometry import LineTensors, project
from .base import OneShot, GuidanceScene, Triggered, longitudinal_gap, with_current


@functools.lru_cache(maxsize=64)
def braking_profile(v0: float, decel: float, v_min: float, steps: int, dt: float) -> tuple[torch.Tensor, torch.Tensor]:
    """(v*(k), s*(k)) for k = 1..steps. Cached: one profile serves every guided step of a plan (read only)."""
    k = torch.arange(1, steps + 1, dtype=torch.float64)
    v = torch.clamp(v0 - decel * k * dt, min=min(v_min, v0))
    return v, torch.cumsum(v * dt, 0)


def braking_energy(pos: torch.Tensor, heading: torch.Tensor, s_star: torch.Tensor, hold: bool = False) -> torch.Tensor:
    """(1/tau) sum_k relu(s(k) - s*(k))^2 for positions [B, T+1, 2] (k = 0 current), heading [2];
    with `hold`, (s(k) - s*(k))^2 (the profile followed from both sides)."""
    s = ((pos[:, 1:] - pos[:, :1]) * heading.to(pos)).sum(-1)
    r = s - s_star.to(pos)
    return ((r if hold else torch.relu(r)) ** 2).mean(-1)


def keep_in_lane_energy(pos: torch.Tensor, lane: LineTensors) -> torch.Tensor:
    """Mean squared lateral offset [B] of positions [B, T, 2] from the adversary's own lane."""
    return (project(lane, pos, extend=True)[1][..., 0] ** 2).mean(-1)


@dataclass
class Braking(Triggered):
    agent: int
    decel: float = 3.0
    v_min: float = 2.0
    trigger_distance: float = 60.0
    keep_in_lane: float = 1.0  # weight of the companion term; 0 turns it off
    plan_dt: float = 0.1
    always: bool = False
    hold: bool = False

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.trigger = OneShot(self.always)
        self.v_star: float | None = None
        self.lane: LineTensors | None = None

    def update(self, scene: GuidanceScene) -> None:
        gap = longitudinal_gap(scene, self.agent)
        was = self.trigger.fired
        if self.trigger.check(0.0 < gap <= self.trigger_distance):
            if not was or self.v_star is None:
                self.v_star = float(scene.speed[self.agent])
            else:
                self.v_star = max(self.v_min, self.v_star - self.decel * self.plan_dt)
            if scene.map is not None and self.keep_in_lane > 0:
                c = scene.current[self.agent].double().numpy()
                self.lane = scene.map.lane_of(c[:2], float(torch.atan2(torch.tensor(c[3]), torch.tensor(c[2]))))

    def profile(self, steps: int, dt: float) -> tuple[torch.Tensor, torch.Tensor]:
        return braking_profile(self.v_star, self.decel, self.v_min, steps, dt)

    def __call__(self, traj: torch.Tensor, scene: GuidanceScene) -> torch.Tensor:
        if not self.active:
            return traj.new_zeros(traj.shape[0])
        pos = with_current(traj, scene, [self.agent])[:, 0]
        h = scene.current[self.agent, 2:4]
        h = h / h.norm().clamp(min=1e-6)
        _, s_star = self.profile(traj.shape[2], scene.dt)
        e = braking_energy(pos, h, s_star, self.hold)
        if self.lane is not None and self.keep_in_lane > 0:
            e = e + self.keep_in_lane * keep_in_lane_energy(pos[:, 1:], self.lane.to(traj.dtype))
        return e
