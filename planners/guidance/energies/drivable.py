"""Drivable-area compliance (PLUTO): coverage circles against a signed distance to the road.

E_DA = (1 / tau N_c) sum_k sum_i relu(R_c - D(c_i(k))), D > 0 on the road. D is the analytic distance to
the union of lane strips near the scene (geometry.signed_distance): exact along lanes, smooth, and
differentiable, unlike a rasterised ESDF. Junction interiors are covered by SUMO's internal lanes.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from ..geometry import Polylines, signed_distance
from .base import Scene, Stateless, coverage_circles


def drivable_energy(centres: torch.Tensor, radius: torch.Tensor, lanes: Polylines) -> torch.Tensor:
    """Mean penetration [B] of circles centres [B, R, T, n, 2] with radii [R] into the off-road region."""
    sdf = signed_distance(lanes, centres)
    return torch.relu(radius[None, :, None, None] - sdf).mean(dim=(-1, -2)).sum(-1)


@dataclass
class DrivableArea(Stateless):
    rows: tuple[int, ...] = (0,)
    circles: int = 3

    def __call__(self, traj: torch.Tensor, scene: Scene) -> torch.Tensor:
        lanes = scene.require_map("drivable_area").lanes
        c, r = coverage_circles(traj, scene, self.rows, self.circles)
        return drivable_energy(c, r, lanes.to(traj.dtype))
