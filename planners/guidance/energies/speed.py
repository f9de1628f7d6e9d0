"""Target-speed band for the ego (the paper's speed-maintenance energy, "Guidance: DAPSE").

The paper prints the band with its hinge terms swapped (it would penalise speeds inside the band); the
intended energy, written here, is relu(v - v_high)^2 + relu(v_low - v)^2 per step, averaged over the
steps from `settle_s` on (the first second cannot change speed by much without a jerk).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from .base import GuidanceScene, Stateless, smooth_norm, step_velocity, with_current


def speed_band(pos: torch.Tensor, v_low: float, v_high: float, dt: float, start: int = 0) -> torch.Tensor:
    """Mean squared band violation [...] of positions [..., T+1, 2] (k = 0 is the current position)."""
    v = smooth_norm(step_velocity(pos, dt))[..., start:]
    return (torch.relu(v - v_high) ** 2 + torch.relu(v_low - v) ** 2).mean(-1)


@dataclass
class TargetSpeed(Stateless):
    v_low: float
    v_high: float
    rows: tuple[int, ...] = (0,)
    settle_s: float = 0.0
    order = 1  # a function of velocities: samplers precondition its steps (common.explicit_step)

    def __post_init__(self) -> None:
        if self.v_low > self.v_high:
            raise ValueError(f"target_speed: v_low {self.v_low} > v_high {self.v_high}")

    def __call__(self, traj: torch.Tensor, scene: GuidanceScene) -> torch.Tensor:
        start = int(round(self.settle_s / scene.dt))
        return speed_band(with_current(traj, scene, self.rows), self.v_low, self.v_high, scene.dt, start).sum(1)


@dataclass
class SpeedBand:
    """The band f v0 +- half around the ego's speed v0 at the first plan after reset (latched): the closed-loop
    form of guidance-eval's target-speed task, whose band follows the scene's current speed - re-read every
    plan it would walk the speed down by f per plan. `margin` aims that far inside the band (DPS and DAPSE land
    on the edge they step towards)."""

    factor: float = 0.8
    half: float = 1.0
    margin: float = 0.4
    settle_s: float = 0.0
    rows: tuple[int, ...] = (0,)
    v0: float | None = None
    order = 1

    def __post_init__(self) -> None:
        if self.half < 0 or self.margin < 0 or self.factor < 0:
            raise ValueError("speed_band: factor, half and margin must be >= 0")

    @property
    def active(self) -> bool:
        return True

    @property
    def band(self) -> tuple[float, float]:
        """The goal band (m/s); the energy's is `margin` inside it."""
        v0 = 0.0 if self.v0 is None else self.v0
        return self.factor * v0 - self.half, self.factor * v0 + self.half

    def update(self, scene: GuidanceScene) -> None:
        if self.v0 is None:
            self.v0 = float(scene.speed[0])

    def reset(self) -> None:
        self.v0 = None

    def __call__(self, traj: torch.Tensor, scene: GuidanceScene) -> torch.Tensor:
        lo, hi = self.band
        m = min(self.margin, 0.5 * (hi - lo))
        start = int(round(self.settle_s / scene.dt))
        return speed_band(with_current(traj, scene, self.rows), lo + m, hi - m, scene.dt, start).sum(1)
