"""Target-speed band for the ego (the paper's speed-maintenance energy, "Guidance: DAPSE").

The paper prints the band with its hinge terms swapped (it would penalise speeds inside the band); the
intended energy, written here, is relu(v - v_high)^2 + relu(v_low - v)^2 per step, averaged over the
steps from `settle_s` on (the first second cannot change speed by much without a jerk).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from .base import Scene, Stateless, smooth_norm, step_velocity, with_current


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

    def __call__(self, traj: torch.Tensor, scene: Scene) -> torch.Tensor:
        start = int(round(self.settle_s / scene.dt))
        return speed_band(with_current(traj, scene, self.rows), self.v_low, self.v_high, scene.dt, start).sum(1)
