"""Headway guard for the ego: keep a time gap to whatever will be in front of it, as IDM's desired gap does.

Per neighbour j and step k: lon, lat = neighbour minus ego box centre in the ego's frame at k (its sampled
heading channels). A neighbour is in front when 0 < lon and |lat| < (W_ego + W_j)/2 + lat_margin (a hard
indicator, no gradient through it); then the gap lon - (L_ego + L_j)/2 must reach d0 + time_gap * v_ego(k).
E = sum_j mean_k in_front * relu(required - gap)^2. Two hypotheses of where each neighbour goes: its row of
the ego's own joint sample, and its observed velocity held for `cv_s` seconds - the model's prediction lags a
cut-in that the neighbour's lateral velocity already shows. Nothing else is read: no roles, no identities.
The ego answers along its path only (base.along_path): it brakes, it does not swerve.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from .base import GuidanceScene, Stateless, along_path, smooth_norm, step_velocity, unit_headings, with_current
from .ttc import neighbours


def headway_deficit(ego: torch.Tensor, heading: torch.Tensor, v_ego: torch.Tensor, others: torch.Tensor,
                    half_w: torch.Tensor, half_l: torch.Tensor, d0: float, time_gap: float,
                    lat_margin: float) -> torch.Tensor:
    """Energy [B] from ego box centres [B, T, 2], unit headings [B, T, 2] (detached), speeds [B, T], neighbour
    centres [B, N, T, 2] and the pair's half widths / half lengths [N]."""
    d = others - ego[:, None]
    lon = (d * heading[:, None]).sum(-1)
    lat = d[..., 1] * heading[:, None, :, 0] - d[..., 0] * heading[:, None, :, 1]
    # a hard corridor: any soft edge leaks - times a squared deficit of ~25 m, a car beside the ego in the next
    # lane (|lat| ~ 3 m) brakes it to a stop in dense traffic (measured: No-Adv 94 -> 66)
    inside = ((lat.abs() < half_w[None, :, None] + lat_margin) & (lon > 0)).to(lon.dtype)
    required = d0 + time_gap * v_ego[:, None]
    deficit = torch.relu(required - (lon - half_l[None, :, None]))
    return (inside.detach() * deficit ** 2).mean(-1).sum(-1)


@dataclass
class HeadwayGuard(Stateless):
    d0: float = 2.0
    time_gap: float = 1.0
    lat_margin: float = 0.2
    cv_s: float = 3.0
    rows: tuple[int, ...] = (0,)
    order = 1  # a function of the ego's speed profile: the samplers step in velocities
    tangential = True  # ... along the ego's own path (base.along_path)

    def __post_init__(self) -> None:
        if self.d0 < 0 or self.time_gap < 0 or self.cv_s < 0:
            raise ValueError("headway: d0, time_gap and cv_s must be >= 0")

    def __call__(self, traj: torch.Tensor, scene: GuidanceScene) -> torch.Tensor:
        others = neighbours(scene)
        if not others:
            return traj.new_zeros(traj.shape[0])
        traj = along_path(traj, scene, [0])
        # the frame: the sample's own heading channels (the first waypoint's direction from the rear axle
        # tilts by several degrees, enough to swing a car 10 m ahead in the next lane into the corridor)
        h = unit_headings(traj, scene, [0], from_positions=False).detach()[:, 0]
        rear = traj[:, 0, :, :2]
        ego = rear + scene.center_offset[0].to(traj) * h
        v = smooth_norm(step_velocity(with_current(traj, scene, [0])[:, 0], scene.dt))
        half_w = 0.5 * (scene.width[0] + scene.width[others]).to(traj)
        half_l = 0.5 * (scene.length[0] + scene.length[others]).to(traj)
        pred = traj[:, others, :, :2].detach()
        e = headway_deficit(ego, h, v, pred, half_w, half_l, self.d0, self.time_gap, self.lat_margin)
        K = min(traj.shape[2], int(round(self.cv_s / scene.dt)))
        if K > 0:
            t = scene.dt * torch.arange(1, K + 1, dtype=traj.dtype)
            cv = scene.current[others, None, :2].to(traj) + t[None, :, None] * scene.velocity[others, None].to(traj)
            e = e + headway_deficit(ego[:, :K], h[:, :K], v[:, :K], cv[None].expand(traj.shape[0], -1, -1, -1),
                                    half_w, half_l, self.d0, self.time_gap, self.lat_margin)
        return e
