"""Drivable-area compliance (PLUTO): coverage circles against a signed distance to the road.

E_DA = (1 / tau N_c) sum_k sum_i relu(R_c - D(c_i(k))), D > 0 on the road. D is the distance to the road
edge near the scene (geometry.signed_distance: the sign from the lane strips, the magnitude from the
boundary polylines): exact, and differentiable, unlike a rasterised ESDF. Junction interiors are covered by SUMO's internal lanes.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from ..geometry import SceneMap
from .base import GuidanceScene, Stateless, coverage_circles


def drivable_energy(centres: torch.Tensor, radius: torch.Tensor, smap: SceneMap) -> torch.Tensor:
    """Mean penetration [B] of circles centres [B, R, T, n, 2] with radii [R] into the off-road region."""
    sdf = smap.signed_distance(centres)
    return torch.relu(radius[None, :, None, None] - sdf).mean(dim=(-1, -2)).sum(-1)


@dataclass
class DrivableArea(Stateless):
    rows: tuple[int, ...] = (0,)
    circles: int = 3
    heading_grad: bool = False  # differentiate through the heading too (exact gradient, zig-zags in DPS)
    range_m: float | None = None  # ignore circles farther than this from the ego (beyond the lane geometry)

    def __call__(self, traj: torch.Tensor, scene: GuidanceScene) -> torch.Tensor:
        smap = scene.require_map("drivable_area")
        c, r = coverage_circles(traj, scene, self.rows, self.circles, self.heading_grad)
        if self.range_m is None:
            return drivable_energy(c, r, smap)
        keep = (c.detach().norm(dim=-1) <= self.range_m).to(c.dtype)
        pen = torch.relu(r[None, :, None, None] - smap.signed_distance(c)) * keep
        return (pen.sum(dim=(-1, -2)) / keep.sum(dim=(-1, -2)).clamp(min=1)).sum(-1)
