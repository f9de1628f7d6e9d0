"""Glue shared by the samplers: energies on normalised x0, row masks, headings from guided waypoints."""
from __future__ import annotations

import math
from typing import Callable

import torch

from planners.diffusion.normalise import traj_from_model, traj_to_model

from .energies.base import Energy, GuidanceScene, headings_from_positions

EnergyFn = Callable[[torch.Tensor], torch.Tensor]


def energy_on_model(energy: Energy, scene: GuidanceScene) -> EnergyFn:
    """E(x0) for normalised ego-frame x0 [B, A, T, 4]: converted to metres inside, so autograd sees the map."""
    return lambda x0: energy(traj_from_model(x0), scene)


def row_mask(x: torch.Tensor, rows) -> torch.Tensor:
    """[1, A, 1, 1] mask of the agent rows guidance may move."""
    m = torch.zeros(1, x.shape[1], 1, 1, dtype=x.dtype)
    m[0, list(rows)] = 1.0
    return m


def recompute_headings(x0: torch.Tensor, scene: GuidanceScene, rows) -> torch.Tensor:
    """Replace cos/sin of the selected rows by the direction of their (guided) waypoints (normalised x0)."""
    m = traj_from_model(x0)
    rows = list(rows)
    cur = scene.current[rows].to(x0)
    pos = torch.cat([cur[None, :, None, :2].expand(x0.shape[0], -1, 1, -1), m[:, rows, :, :2]], 2)
    first = cur[None, :, 2:4].expand(x0.shape[0], -1, -1)
    h = headings_from_positions(pos, first)
    out = m.clone()
    out[:, rows, :, 2:4] = h
    return traj_to_model(out)


def explicit_step(g: torch.Tensor, lr: float, order: int = 0, dt: float = 0.1, max_step: float | None = 2.0) -> torch.Tensor:
    """Displacement [..., T, 2] in metres from the energy gradient g [..., T, 2] (metres), with an explicit size.

    order 0 (position energies): delta_k = -lr T g_k, clipped to max_step metres per waypoint; for a mean of
    squared position residuals lr = 0.5 cancels the residual in one step.
    order 1 (speed energies): gradient descent on positions is hopelessly ill-conditioned for a function of
    p_k - p_(k-1) (a zig-zag grows unless lr < ~0.002), so the step is taken in the velocities v_k the
    waypoints integrate: g_v = dt * sum_(j>=k) g_j, dv = -lr T g_v (clipped to max_step m/s),
    delta = dt * cumsum(dv); lr = 0.5 puts the speed on the band edge in one step.
    """
    T = g.shape[-2]
    if order == 0:
        d = -lr * T * g
    else:
        gv = dt * torch.flip(torch.cumsum(torch.flip(g, [-2]), -2), [-2])
        d = -lr * T * gv
    if max_step is not None:
        n = d.norm(dim=-1, keepdim=True)
        d = d * torch.clamp(max_step / n.clamp(min=1e-12), max=1.0)
    return d if order == 0 else dt * torch.cumsum(d, -2)


def smooth_in_time(delta: torch.Tensor, sigma_steps: float) -> torch.Tensor:
    """delta [..., T, 2] convolved along T with a normalised Gaussian; before k = 0 the displacement is 0.

    Energies whose gradient lands on a few waypoints (TTC's soft minimum over steps, a collision or a
    road edge touched at a few steps) would otherwise yank single waypoints and leave a kinked path no
    tracker can drive. The current pose is pinned, so the kernel sees zeros before the first waypoint
    (no jump at the start); at the far end the kernel is renormalised (the horizon's end is free).
    """
    if sigma_steps <= 0:
        return delta
    T = delta.shape[-2]
    pad = int(math.ceil(3 * sigma_steps))
    k = torch.arange(-pad, T, dtype=delta.dtype)
    w = torch.exp(-0.5 * ((k[pad:, None] - k[None, :]) / sigma_steps) ** 2)
    w = w / w.sum(-1, keepdim=True)
    zeros = delta.new_zeros(*delta.shape[:-2], pad, delta.shape[-1])
    return torch.einsum("ij,...jc->...ic", w, torch.cat([zeros, delta], -2))


def energy_step(g: torch.Tensor, lr: float, order: int, dt: float, max_step: float | None,
                smooth_s: float = 0.0) -> torch.Tensor:
    """explicit_step, then smoothed along time for position energies (order-1 steps are integrated
    velocities, smooth already: smoothing them only cost compliance)."""
    d = explicit_step(g, lr, order, dt, max_step)
    return smooth_in_time(d, smooth_s / dt) if order == 0 else d
