"""DAPSE (the paper's Eq. for DAPS with an energy): decoupled annealing with Langevin steps on x0.

Per annealing level t_i (high noise -> low):
  1. x0_hat = reverse ODE (DPM-Solver++) from x_t down to ~0 - the unguided clean estimate;
  2. J Langevin steps on x0 targeting N(x0; x0_hat, r_t^2 I) * exp(-beta E(x0)):
       x0 <- x0 - eta (x0 - x0_hat)/r_t^2 - eta beta grad E(x0) + sqrt(2 eta) eps;
  3. re-noise to the next level in VP form x = a_next x0 + s_next eps (the only inputs the model knows).
After the last level the output is either the last Langevin sample ("langevin", exact in the limit) or a
re-noise to `final_t` plus one short reverse ODE ("denoise", the paper's figure: it removes the jitter the
Langevin noise leaves).

x0_hat: DAPS centres the Gaussian on the reverse-ODE solution, which is a *sample* of the prior, not the
posterior mean, so with the true posterior variance it over-disperses (measured on a 2-D Gaussian: 1.6x
the covariance); "tweedie" (the model's x0 prediction = E[x0 | x_t]) with r_t = the true posterior std
makes the scheme exact at convergence, which tests/test_guidance_dapse.py checks analytically.

Langevin runs in the model's normalised units, where r_t = r_scale * sigma_t/alpha_t (DAPS' r_t = sigma_VE).
Step size (`eta_scale`): "none" is the paper's update as written - one absolute eta, decaying linearly from 1
to eta_end over levels as DAPS does; "r2" (the project's stabilised variant) makes the step eta * r_t^2 *
decay_i, so the reconstruction term contracts by the same factor at every level whatever r_t is. Only the
guided rows move; the others keep x0_hat.

Presets, and what each is (docs/guidance.md#presets; model calls after the encoder: `model_calls`):
- "paper": the paper's Eq. (dapse) as written - annealed levels, reverse-ODE x0_hat, Langevin with full
  noise, absolute eta, r_t = sigma/alpha uncapped, no energy clip, VP re-noise, ends on the last Langevin
  sample;
- "default": the stabilised DAPSE - eta scaled by r_t^2, r_t capped at r_max (10 m), the energy step clipped
  to 1 m per waypoint, a final re-noise + short reverse ODE;
- "fast": deterministic energy descent for 10 Hz replanning - no Langevin noise, explicit energy steps in
  metres, ends on the last descent iterate (a MAP-like point, not a posterior sample);
- "accurate": "default" with more levels, ODE and Langevin steps.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import torch

from planners.diffusion import sde, solver

from .common import energy_step

EnergyFn = Callable[[torch.Tensor], torch.Tensor]


@dataclass
class DAPSEConfig:
    levels: int = 4
    t_max: float = 1.0
    t_min: float = 0.02
    ode_steps: int = 3
    J: int = 10
    eta: float = 0.1
    eta_end: float = 0.5
    eta_scale: str = "r2"  # "r2": step eta * r_t^2 (stabilised); "none": eta as written in the paper
    beta: float = 1.0
    r_scale: float = 1.0
    r_max: float | None = 0.5  # cap on r_t (normalised; 0.5 = 10 m): sigma/alpha is ~150 at t = 1
    energy_clip: float | None = 1.0  # metres per waypoint per Langevin step for the energy term (explicit step size)
    energy_lr: float | None = None  # explicit energy step lr * T * dE/dp (metres, as DPS) in place of eta * beta
    noise_scale: float = 1.0  # Langevin noise factor: 1 = the paper's sampler; < 1 trades diversity for smoothness
    smooth_s: float = 0.0  # > 0 (with energy_lr): Gaussian smoothing of each energy step along time, as DPS
    final: str = "denoise"
    final_t: float = 0.01
    final_steps: int = 2
    temperature: float = 0.5
    x0_hat: str = "ode"  # "ode": DAPS' reverse-ODE estimate; "tweedie": one model call, the posterior mean
    r_t: Callable[[float], float] | None = field(default=None, repr=False)  # overrides r_scale * sigma/alpha

    def __post_init__(self) -> None:
        if self.final not in ("denoise", "langevin"):
            raise ValueError(f"dapse final {self.final!r}: denoise or langevin")
        if self.x0_hat not in ("ode", "tweedie"):
            raise ValueError(f"dapse x0_hat {self.x0_hat!r}: ode or tweedie")
        if self.eta_scale not in ("r2", "none"):
            raise ValueError(f"dapse eta_scale {self.eta_scale!r}: r2 or none")
        if self.levels < 1 or self.J < 0 or self.ode_steps < 1:
            raise ValueError("dapse needs levels >= 1, J >= 0, ode_steps >= 1")


PRESETS = {
    # the paper's update as written (Eq. dapse), sized for a planner: 4 levels x 2 ODE steps x 10 Langevin steps.
    # eta = 1e-3 (normalised units, 1 = 20 m): the reconstruction term contracts by eta/r_t^2 per step, which
    # must stay < 1 at the last level (r = sigma/alpha = 0.077 at t = 0.02: 0.08 with the decay to 0.5).
    "paper": dict(levels=4, t_max=1.0, t_min=0.02, ode_steps=2, J=10, eta=1e-3, eta_end=0.5, eta_scale="none",
                  r_max=None, energy_clip=None, noise_scale=1.0, final="langevin", x0_hat="ode"),
    # 10 Hz replanning: deterministic energy descent, 2 levels x 2 ODE steps (model_calls: 6 after the encoder;
    # the unguided plan is 10).
    # Measured on the shipped DiT / SSDS (guidance-eval target speed): with noise_scale = 1 the Langevin jitter
    # (r_t ~ metres per waypoint) dominates a stiff speed energy, so the planner preset damps the noise and takes
    # explicit energy steps; it ends on the Langevin sample, because the re-noise + reverse ODE of "denoise"
    # undoes the guidance: at t = 0.003-0.02 the small model's x0 prediction pulls the waypoints back to the
    # prior's speed (band energy 0.00 -> 1.9, band met 100 % -> 0 %). "default" is the paper's update as written.
    "fast": dict(levels=2, t_max=1.0, t_min=0.02, ode_steps=2, J=10, eta=0.15, r_scale=0.5, final="langevin",
                 noise_scale=0.0, energy_lr=0.5, energy_clip=2.0, smooth_s=0.3),
    "default": dict(),
    "accurate": dict(levels=8, ode_steps=4, J=30),
}


def levels(cfg: DAPSEConfig) -> list[float]:
    """Annealing levels uniform in logSNR from t_max to t_min."""
    if cfg.levels == 1:
        return [cfg.t_max]
    ls = torch.linspace(sde.lam(cfg.t_max), sde.lam(cfg.t_min), cfg.levels).tolist()
    return [cfg.t_max] + [sde.t_of_lambda(l) for l in ls[1:-1]] + [cfg.t_min]


def r_of(cfg: DAPSEConfig, t: float) -> float:
    if cfg.r_t is not None:
        return cfg.r_t(t)
    r = cfg.r_scale * sde.sigma(t) / sde.alpha(t)
    return r if cfg.r_max is None else min(cfg.r_max, r)


def step_size(cfg: DAPSEConfig, r: float, level: int, n_levels: int) -> float:
    """The Langevin step at one level: eta decaying linearly to eta_end, times r_t^2 when stabilised."""
    decay = 1.0 + (cfg.eta_end - 1.0) * (level / max(1, n_levels - 1))
    return cfg.eta * decay * (r ** 2 if cfg.eta_scale == "r2" else 1.0)


def model_calls(cfg: DAPSEConfig) -> int:
    """Denoiser calls of one sample after the encoder (tests count them against dapse_sample's)."""
    per_level = 1 if cfg.x0_hat == "tweedie" else solver.model_calls(cfg.ode_steps)
    final = solver.model_calls(cfg.final_steps) if cfg.final == "denoise" else 0
    return cfg.levels * per_level + final


def ode_x0(denoise, x: torch.Tensor, t: float, steps: int, t_end: float = 1e-3) -> torch.Tensor:
    """Reverse probability-flow ODE from x at t to a clean estimate."""
    if t <= t_end:
        return denoise(x, t)
    return solver.sample(denoise, x, solver.time_steps(steps, t, t_end, "logsnr"))


def langevin(x0: torch.Tensor, x0_hat: torch.Tensor, energy: EnergyFn | None, r: float, eta: float, beta: float,
             J: int, mask: torch.Tensor | float = 1.0, generator: torch.Generator | None = None,
             clip: float | None = None, noise_scale: float = 1.0, energy_lr: float | None = None,
             pos_scale: float = 20.0, order: int = 0, dt: float = 0.1, smooth_s: float = 0.0) -> torch.Tensor:
    """J steps of the DAPSE update (Eq. dapse) on the rows where mask = 1.

    clip bounds the energy term's displacement per point (norm over the last axis, in x's units): stiff
    energies (speed is a difference of positions / 0.1 s) would otherwise blow up a step sized for r_t.
    energy_lr replaces eta * beta by the explicit DPS-style step lr * T * dE/dp in metres (pos_scale = metres
    per unit of x), so the energy step no longer depends on r_t.
    """
    x = x0.detach().clone()
    for _ in range(J):
        grad_rec = (x - x0_hat) / r ** 2
        if energy is not None and beta > 0:
            with torch.enable_grad():
                xg = x.clone().requires_grad_(True)
                e = energy(xg).sum()
                g = torch.autograd.grad(e, xg, allow_unused=True)[0] if e.requires_grad else None
            g = torch.zeros_like(x) if g is None else g
        else:
            g = torch.zeros_like(x)
        if energy_lr is not None:  # explicit step in metres on the positions (x: [..., T, 4] trajectories)
            d = energy_step(g[..., :2] / pos_scale, energy_lr, order, dt, None if clip is None else clip * pos_scale,
                            smooth_s)
            step_e = torch.zeros_like(x)
            step_e[..., :2] = -d / pos_scale
        else:
            step_e = eta * beta * g
        if clip is not None and energy_lr is None:
            n = step_e.norm(dim=-1, keepdim=True)
            step_e = step_e * torch.clamp(clip / n.clamp(min=1e-12), max=1.0)
        noise = torch.randn(x.shape, generator=generator, dtype=x.dtype)
        x = x + mask * (-eta * grad_rec - step_e + noise_scale * math.sqrt(2 * eta) * noise)
    return x


@dataclass
class DAPSETrace:
    """Intermediate samples for the paper's figure: first unguided x0_hat, first Langevin output, final."""

    unguided: torch.Tensor | None = None
    langevin: torch.Tensor | None = None
    final: torch.Tensor | None = None
    model_calls: int = 0


def dapse_sample(denoise, x_T: torch.Tensor, energy: EnergyFn | None, cfg: DAPSEConfig = DAPSEConfig(),
                 mask: torch.Tensor | float = 1.0, generator: torch.Generator | None = None,
                 trace: DAPSETrace | None = None, clip_scale: float = 20.0, order: int = 0) -> torch.Tensor:
    """Sample of the tilted distribution q0(x0) exp(-beta E(x0)) starting from x_T at level t_max.

    clip_scale converts energy_clip (metres) to x's units (20: the model's position scale)."""
    calls = [0]

    def counted(x, t):
        calls[0] += 1
        return denoise(x, t)

    ts = levels(cfg)
    x = x_T
    x0 = x_T
    for i, t in enumerate(ts):
        x0_hat = counted(x, t) if cfg.x0_hat == "tweedie" else ode_x0(counted, x, t, cfg.ode_steps)
        r = r_of(cfg, t)
        eta = step_size(cfg, r, i, len(ts))
        clip = None if cfg.energy_clip is None else cfg.energy_clip / clip_scale
        x0 = langevin(x0_hat, x0_hat, energy, r, eta, cfg.beta, cfg.J, mask, generator, clip, cfg.noise_scale,
                      cfg.energy_lr, clip_scale, order, smooth_s=cfg.smooth_s)
        x0 = mask * x0 + (1 - mask) * x0_hat if torch.is_tensor(mask) else x0
        if trace is not None and i == 0:
            trace.unguided, trace.langevin = x0_hat.detach().clone(), x0.detach().clone()
        if i + 1 < len(ts):
            t_next = ts[i + 1]
            eps = torch.randn(x0.shape, generator=generator, dtype=x0.dtype)
            x = sde.alpha(t_next) * x0 + sde.sigma(t_next) * eps
    if cfg.final == "denoise":
        eps = torch.randn(x0.shape, generator=generator, dtype=x0.dtype)
        x = sde.alpha(cfg.final_t) * x0 + sde.sigma(cfg.final_t) * eps
        x0 = ode_x0(counted, x, cfg.final_t, cfg.final_steps)
    if trace is not None:
        trace.final, trace.model_calls = x0.detach().clone(), calls[0]
    return x0
