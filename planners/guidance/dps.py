"""DPS for the adversary: gradient steps on the x0 estimate at low noise, on selected rows only.

DPS is Chung et al.'s (ICLR 2023). Under the VP SDE, guidance written into the noise prediction moves x0 by
s sigma_t^2/alpha_t grad, which is ~0 at t = 0.01, so "DPS at low noise" done that way does nothing. Here the
step is applied to the model's x0 estimate itself (straight-through, dx0/dx_t = I as in Diffusion Planner)
with an explicit size in metres, at every solver step with t <= t_guide and on the final output. The schedule has 20 steps (the fast
path, the default: 8), three quarters of them uniform in logSNR over [8e-4, 0.1]. Headings of the guided rows are recomputed from the
guided waypoints, as the paper does before tracking.

Step: common.explicit_step - delta = -lr * T * dE/dp per waypoint (T = horizon steps; for a mean of squared
residuals, lr = 0.5 cancels the residual in one step), clipped to max_step; speed energies (order 1) step in
the velocities the waypoints integrate.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from planners.diffusion import solver
from planners.diffusion.normalise import traj_from_model, traj_to_model

from .analytic import position_grad, position_step
from .common import energy_step, recompute_headings
from .energies.base import Energy, GuidanceScene, unit_headings


@dataclass
class DPSConfig:
    steps: int = 20
    t_guide: float = 0.1
    t_end: float = 8e-4
    lr: float = 0.3
    inner: int = 1
    max_step: float = 2.0
    temperature: float = 0.5
    recompute_heading: bool = True
    smooth_s: float = 0.0  # > 0: Gaussian smoothing (this std, seconds) of each position-energy step along time
    exact: bool = False  # the reference sampler (tests, benchmarks): the model's own forward, all `steps`
    fast_steps: int = 8  # solver steps of the fast path (exact = False), same low-noise schedule shape


PRESETS = {
    # closed loop (the default): a planner replanning at 5-10 Hz nudges every plan, and stronger steps made
    # tracked vehicles weave (keep-lane ego across the lane line; stress adversary: lateral-acceleration
    # realism 0.2 -> 0.8 on combined-straight)
    "replan": dict(),
    # the reference for the tests and benchmarks (today's sampler: 20 steps, the model's own forward)
    "exact": dict(exact=True),
    # one sample must meet the goal on its own (guidance-eval): the reverse ODE between guided steps pulls
    # waypoints back to the prior, and one 0.3 step left cut-ins ~1 m short of the ego lane (22 % met);
    # two 0.5 steps centre them (100 %), and smoothing over 0.3 s keeps the sparse gradients of TTC,
    # collision and drivable area from kinking single waypoints (TTC jerk 468 -> 26 m/s^3)
    "single": dict(lr=0.5, inner=2, smooth_s=0.3, fast_steps=20),  # open loop, no time budget: all 20 steps
}


def schedule(cfg: DPSConfig) -> list[float]:
    """The solver times. The fast path takes fewer of them: `fast_steps` (8) instead of `steps` (20), 9 model
    calls and 7 guided steps instead of 21 and 15 (docs/guidance.md#fast-guided-sampling)."""
    steps = cfg.steps if cfg.exact else max(1, min(cfg.steps, cfg.fast_steps))
    return solver.time_steps(steps, 1.0, cfg.t_end, "low-noise")


def guidance_step(x0: torch.Tensor, energy: Energy, scene: GuidanceScene, rows, lr: float, inner: int = 1,
                  max_step: float = 2.0, smooth_s: float = 0.0, analytic: bool = False) -> torch.Tensor:
    """x0 (normalised) after `inner` explicit gradient steps in metres on the positions of `rows`.

    Only those rows' positions carry gradients: the other rows are the scene the energy reacts to, so
    autograd builds no graph through them (the step on them was masked to zero anyway). A weighted sum of
    position and speed energies takes each group's step in its own order (composition.Weighted.by_order).
    `analytic`: the gradients from analytic.py where it has them (the fast sampler), else autograd.
    """
    idx = torch.as_tensor(sorted(set(int(r) for r in rows)), dtype=torch.long)
    m = traj_from_model(x0).detach()
    groups = step_groups(energy)
    for _ in range(inner):
        delta = None
        for (order, tangential), part in groups:
            g = position_grad(part, m, scene, idx.tolist()) if analytic else None
            if g is None:
                with torch.enable_grad():
                    p = m[:, idx, :, :2].clone().requires_grad_(True)
                    pos = m[..., :2].index_copy(1, idx, p)
                    e = part(torch.cat([pos, m[..., 2:]], -1), scene).sum()
                    # every term idle (zeros without a graph): nothing to step
                    g = torch.autograd.grad(e, p, allow_unused=True)[0] if e.requires_grad else None
            if g is None:
                continue
            if tangential:  # a step in arc length along the waypoints' own path (a chord would leave a curve)
                d = slide_step(m, scene, idx, g, lr, order, max_step, smooth_s)
            else:
                d = energy_step(g, lr, order, scene.dt, max_step, smooth_s)
            delta = d if delta is None else delta + d
        if delta is None:
            break
        moved = m[:, idx]
        m = m.index_copy(1, idx, torch.cat([moved[..., :2] + delta, moved[..., 2:]], -1))
    return traj_to_model(m)


def step_groups(energy: Energy) -> list[tuple[tuple[int, bool], Energy]]:
    """The energy's parts by how their steps are taken: ((order, tangential), part) (composition.Weighted.by_order)."""
    if hasattr(energy, "by_order"):
        return energy.by_order()
    return [((getattr(energy, "order", 0), bool(getattr(energy, "tangential", False))), energy)]


def slide_along(path: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """Points at arc lengths s [..., T] along polylines path [..., T+1, 2] (linear, extrapolated past the end)."""
    seg = path[..., 1:, :] - path[..., :-1, :]
    length = seg.norm(dim=-1)
    cum = torch.cat([torch.zeros_like(length[..., :1]), torch.cumsum(length, -1)], -1)
    s = s.clamp(min=0.0)
    i = (torch.searchsorted(cum.contiguous(), s.contiguous()) - 1).clamp(0, seg.shape[-2] - 1)
    frac = (s - cum.gather(-1, i)) / length.gather(-1, i).clamp(min=1e-9)
    return path.gather(-2, i[..., None].expand(*i.shape, 2)) + frac[..., None] * seg.gather(-2, i[..., None].expand(*i.shape, 2))


def slide_step(m: torch.Tensor, scene: GuidanceScene, idx: torch.Tensor, g: torch.Tensor, lr: float, order: int,
               max_step: float, smooth_s: float) -> torch.Tensor:
    """The explicit step of a tangential energy taken on each row's arc length: the gradient's tangential part
    (a scalar per waypoint) is stepped as energy_step does, and each waypoint slides along the polyline
    through the current position and the waypoints by that much."""
    h = unit_headings(m, scene, idx.tolist())
    gs = (g * h).sum(-1, keepdim=True)
    ds = energy_step(torch.cat([gs, torch.zeros_like(gs)], -1), lr, order, scene.dt, max_step, smooth_s)[..., 0]
    cur = scene.current[idx, :2].to(m)[None, :, None].expand(m.shape[0], -1, 1, -1)
    path = torch.cat([cur, m[:, idx, :, :2]], 2)
    s0 = torch.cumsum((path[..., 1:, :] - path[..., :-1, :]).norm(dim=-1), -1)
    return slide_along(path, s0 + ds) - m[:, idx, :, :2]


def dps_sample(denoise, x_T: torch.Tensor, energy: Energy, scene: GuidanceScene, cfg: DPSConfig = DPSConfig(),
               rows=None) -> torch.Tensor:
    """Guided joint sample (normalised x0) from x_T; denoise(x_t, t) -> x0 is the model."""
    rows = energy.rows if rows is None else rows

    def on_x0(x0, t, i):
        if t > cfg.t_guide + 1e-12 or not getattr(energy, "active", True):
            return None
        if not cfg.exact and cfg.smooth_s <= 0:  # the fast sampler: one numpy pass where the energy allows it
            out = position_step(x0, step_groups(energy), scene, rows, cfg.lr, cfg.inner, cfg.max_step,
                                cfg.recompute_heading)
            if out is not None:
                return out
        out = guidance_step(x0, energy, scene, rows, cfg.lr, cfg.inner, cfg.max_step, cfg.smooth_s,
                            analytic=not cfg.exact)
        return recompute_headings(out, scene, rows) if cfg.recompute_heading else out

    return solver.sample(denoise, x_T, schedule(cfg), on_x0=on_x0)
