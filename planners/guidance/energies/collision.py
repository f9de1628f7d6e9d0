"""Collision avoidance for the ego (the paper's future work): keep coverage circles apart.

Per step k and neighbour j: relu(margin + R_ego + R_j - min over circle pairs |c_ego - c_j|)^2, summed over
neighbours, averaged over k. Squared hinge: zero when clear, a growing push as the bodies close in.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from .base import Scene, Stateless, coverage_circles


def circle_clearance(ego_c: torch.Tensor, ego_r: torch.Tensor, oth_c: torch.Tensor, oth_r: torch.Tensor) -> torch.Tensor:
    """Clearance [B, N, T]: smallest centre distance minus both radii. ego_c [B, T, n, 2], oth_c [B, N, T, n, 2]."""
    d = ego_c[:, None, :, :, None, :] - oth_c[:, :, :, None, :, :]
    dist = torch.sqrt((d ** 2).sum(-1) + 1e-6).flatten(-2).min(-1).values
    return dist - ego_r - oth_r[None, :, None]


@dataclass
class CollisionAvoidance(Stateless):
    margin: float = 1.0
    rows: tuple[int, ...] = (0,)
    heading_grad: bool = False  # as DrivableArea: bodies translate with their waypoints by default

    def __call__(self, traj: torch.Tensor, scene: Scene) -> torch.Tensor:
        others = [int(i) for i in torch.nonzero(scene.agent_mask).flatten() if int(i) != 0]
        if not others:
            return traj.new_zeros(traj.shape[0])
        ec, er = coverage_circles(traj, scene, [0], heading_grad=self.heading_grad)
        oc, orad = coverage_circles(traj, scene, others, heading_grad=self.heading_grad)
        clear = circle_clearance(ec[:, 0], er[0], oc, orad)
        return (torch.relu(self.margin - clear) ** 2).sum(1).mean(-1)
