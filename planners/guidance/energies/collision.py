"""Collision avoidance (the paper's future work for the ego): keep coverage circles apart.

Per step k and neighbour j: relu(margin + R_a + R_j - min over circle pairs |c_a - c_j|)^2, summed over
neighbours, averaged over k. Squared hinge: zero when clear, a growing push as the bodies close in.
`agent` 0 guards the ego against everyone; another row (the adversary) is kept clear of everyone but the
ego, which it is meant to challenge - an adversary that rams a bystander is no test of the planner.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from .base import GuidanceScene, Stateless, along_path, coverage_circles
from .ttc import neighbours


def circle_clearance(ego_c: torch.Tensor, ego_r: torch.Tensor, oth_c: torch.Tensor, oth_r: torch.Tensor) -> torch.Tensor:
    """Clearance [B, N, T]: smallest centre distance minus both radii. ego_c [B, T, n, 2], oth_c [B, N, T, n, 2]."""
    d = ego_c[:, None, :, :, None, :] - oth_c[:, :, :, None, :, :]
    dist = torch.sqrt((d ** 2).sum(-1) + 1e-6).flatten(-2).min(-1).values
    return dist - ego_r - oth_r[None, :, None]


def within_reach(traj: torch.Tensor, scene: GuidanceScene, agent: int, others: list[int], margin: float,
                 circles: int = 3) -> list[int]:
    """The neighbours whose bodies come within `margin` of the agent's at some step: the others' hinge terms are
    exactly zero, with zero gradient, so leaving them out changes nothing but the work. A body's circles lie
    within reach = |centre offset| + (n - 1) L / 2n + r of its reference point, so a pair whose reference points
    stay `margin` + both reaches apart cannot touch."""
    if not others:
        return others
    with torch.no_grad():
        rows = [agent] + others
        reach = body_reach(scene.length[rows].to(traj), scene.width[rows].to(traj),
                           scene.center_offset[rows].to(traj), circles)
        gap = (traj[:, others, :, :2] - traj[:, agent:agent + 1, :, :2]).norm(dim=-1).amin(dim=(0, 2))
        near = gap < margin + reach[0] + reach[1:]
    return [j for j, n in zip(others, near.tolist()) if n]


def body_reach(length, width, offset, circles: int = 3):
    """How far a body's coverage circles reach from its reference point (torch or numpy arrays): the centre
    offset, the outermost circle's offset along the body, its radius (base.coverage_circles)."""
    radius = (width ** 2 + (length / circles) ** 2) ** 0.5 / 2.0 - 0.2
    return abs(offset) + (circles - 1) * length / (2 * circles) + radius


@dataclass
class CollisionAvoidance(Stateless):
    margin: float = 1.0
    agent: int = 0
    heading_grad: bool = False  # as DrivableArea: bodies translate with their waypoints by default
    lateral: bool = True  # False: the guarded row may only brake or speed up along its path (base.along_path)

    @property
    def rows(self) -> tuple[int, ...]:
        return (self.agent,)

    @property
    def order(self) -> int:
        """Along the path only, the answer to a contact at 3 s is braking from now on: a velocity-level step."""
        return 0 if self.lateral else 1

    @property
    def tangential(self) -> bool:
        return not self.lateral

    def __call__(self, traj: torch.Tensor, scene: GuidanceScene) -> torch.Tensor:
        others = within_reach(traj, scene, self.agent, neighbours(scene, (0, self.agent)), self.margin)
        if not others:
            return traj.new_zeros(traj.shape[0])
        if not self.lateral:
            traj = along_path(traj, scene, [self.agent])
        ec, er = coverage_circles(traj, scene, [self.agent], heading_grad=self.heading_grad)
        oc, orad = coverage_circles(traj, scene, others, heading_grad=self.heading_grad)
        clear = circle_clearance(ec[:, 0], er[0], oc, orad)
        return (torch.relu(self.margin - clear) ** 2).sum(1).mean(-1)
