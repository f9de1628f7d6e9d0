"""Lead-vehicle braking: penalise progress beyond a braking profile, with a keep-in-lane companion.

s(k) = (p(k) - p(0)) . h0 along the adversary's current heading; s*(k) = sum_{j<=k} v*(j) dt with
v*(j) = max(v_min, v* - decel j dt), i.e. the paper's s*(k) = k v* dt with v* lowered at the set
deceleration down to the minimum speed, resolved inside the horizon. Across replanning steps the
latched v* itself drops by decel * plan_dt per update, so the profile continues where the last plan was.
Only progress *beyond* the profile is penalised (relu), so the energy never pushes a slower vehicle on.
`hold = true` penalises falling behind it too: the vehicle follows the profile and then holds v_min. The
model's own prior, after a hard brake, is to brake on to a stop (SUMO vehicles that brake hard mostly stop in
a jam), which keeps a stress adversary decelerating for most of a scene; holding v_min bounds the braking to
(v* - v_min) / decel seconds; `drop` bounds it to a speed change instead of a speed. `jerk` > 0 ramps the deceleration up at that rate (m/s^3) from the trigger, as a
driver's brake builds up, instead of a step to `decel` (a step is a jerk spike that the realism measure counts).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import torch

from ..geometry import LineTensors, project
from .base import OneShot, GuidanceScene, Triggered, longitudinal_gap, with_current


def speed_lost(t, decel: float, jerk: float = 0.0):
    """Speed shed t seconds after the brake starts: decel t, or with the deceleration ramped up at `jerk` until
    it reaches decel, jerk t^2 / 2 and then decel t - decel^2 / (2 jerk). Works on floats and tensors."""
    if jerk <= 0.0:
        return decel * t
    ramp = decel / jerk
    return torch.where(t <= ramp, 0.5 * jerk * t * t, decel * t - 0.5 * decel * ramp) if torch.is_tensor(t) else (
        0.5 * jerk * t * t if t <= ramp else decel * t - 0.5 * decel * ramp)


@functools.lru_cache(maxsize=64)
def braking_profile(v0: float, decel: float, v_min: float, steps: int, dt: float, jerk: float = 0.0,
                    onset: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """(v*(k), s*(k)) for k = 1..steps from v0, `onset` s into the brake (the ramp state of `speed_lost`).
    Cached: one profile serves every guided step of a plan (read only)."""
    t = torch.arange(1, steps + 1, dtype=torch.float64) * dt
    v = torch.clamp(v0 - (speed_lost(onset + t, decel, jerk) - speed_lost(onset, decel, jerk)), min=min(v_min, v0))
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
    jerk: float = 0.0  # m/s^3: the deceleration builds up at this rate (0: at once)
    drop: float = 0.0  # m/s: brake by at most this much from the speed at the trigger (0: down to v_min)

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.trigger = OneShot(self.always)
        self.v_star: float | None = None
        self.onset = 0.0  # s since the brake started (the ramp's state)
        self.floor = self.v_min  # the speed it brakes down to (v_min, or the trigger speed less `drop`)
        self.lane: LineTensors | None = None

    def update(self, scene: GuidanceScene) -> None:
        gap = longitudinal_gap(scene, self.agent)
        was = self.trigger.fired
        if self.trigger.check(0.0 < gap <= self.trigger_distance):
            if not was or self.v_star is None:
                self.v_star, self.onset = float(scene.speed[self.agent]), 0.0
                self.floor = max(self.v_min, self.v_star - self.drop) if self.drop > 0 else self.v_min
            else:
                lost = speed_lost(self.onset + self.plan_dt, self.decel, self.jerk) - speed_lost(self.onset, self.decel, self.jerk)
                self.v_star, self.onset = max(self.floor, self.v_star - lost), self.onset + self.plan_dt
            if scene.map is not None and self.keep_in_lane > 0:
                c = scene.current[self.agent].double().numpy()
                self.lane = scene.map.lane_of(c[:2], float(torch.atan2(torch.tensor(c[3]), torch.tensor(c[2]))))

    def profile(self, steps: int, dt: float) -> tuple[torch.Tensor, torch.Tensor]:
        return braking_profile(self.v_star, self.decel, self.floor, steps, dt, self.jerk, round(self.onset, 6))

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
