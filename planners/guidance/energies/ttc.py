"""Time-to-collision with a temporal lead (RAP / STRIVE form, the paper's TTC guidance).

The adversary at step k is paired with the ego at step k + lead. Closest approach under constant
velocity: t_ca = max(0, -(dp.dv)/max(|dv|^2, v_min^2)), d_ca = |dp + t_ca dv|. The paper's cost
-exp(-t^2/2lt - d^2/2ld) has no gradient at highway distances (exponent -100 at 20 m), so the default
form is its negative log, softly minimised over k: E = -logsumexp_k(-(t_ca^2/2lt + d_ca^2/2ld)), whose
gradient is a softmax-weighted pull of the closest-approach terms and never vanishes.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from .base import GuidanceScene, Stateless, along_path, step_velocity, with_current


def neighbours(scene: GuidanceScene, skip: tuple[int, ...] = (0,)) -> list[int]:
    """The valid rows of the scene other than `skip`: every neighbour the model predicts."""
    return [int(i) for i in torch.nonzero(scene.agent_mask).flatten() if int(i) not in skip]


def closest_approach(dp: torch.Tensor, dv: torch.Tensor, v_min: float = 0.1) -> tuple[torch.Tensor, torch.Tensor]:
    """(t_ca, d_ca) [...] for relative positions and velocities [..., 2] under constant velocity."""
    s = torch.clamp((dv ** 2).sum(-1), min=v_min ** 2)
    t_ca = torch.relu(-(dp * dv).sum(-1) / s)
    miss = dp + t_ca[..., None] * dv
    return t_ca, torch.sqrt((miss ** 2).sum(-1) + 1e-6)


def ttc_cost(t_ca: torch.Tensor, d_ca: torch.Tensor, lt: float, ld: float, form: str = "neglog") -> torch.Tensor:
    """Energy [...] from per-step closest approaches [..., K]."""
    q = t_ca ** 2 / (2 * lt) + d_ca ** 2 / (2 * ld)
    if form == "neglog":
        return -torch.logsumexp(-q, dim=-1)
    if form == "exp":
        return -torch.exp(-q).sum(-1)
    raise ValueError(f"ttc form {form!r}: neglog or exp")


def ttc_lead(adv: torch.Tensor, ego: torch.Tensor, dt: float, lead: int, lt: float, ld: float,
             v_min: float = 0.1, form: str = "neglog") -> torch.Tensor:
    """TTC energy [B] of adversary positions against ego positions, both [B, T+1, 2] (k = 0 current)."""
    va, ve = step_velocity(adv, dt), step_velocity(ego, dt)  # [B, T, 2], v(k) for k = 1..T
    pa, pe = adv[:, 1:], ego[:, 1:]
    T = pa.shape[1]
    K = T - lead
    if K < 1:
        raise ValueError(f"ttc lead {lead} leaves no step of a {T}-step horizon")
    dp = pa[:, :K] - pe[:, lead:lead + K]
    dv = va[:, :K] - ve[:, lead:lead + K]
    t_ca, d_ca = closest_approach(dp, dv, v_min)
    return ttc_cost(t_ca, d_ca, lt, ld, form)


@dataclass
class TTC(Stateless):
    agent: int
    lead: int = 10
    lt: float = 0.5
    ld: float = 2.0
    v_min: float = 0.1
    form: str = "neglog"

    @property
    def rows(self) -> tuple[int, ...]:
        return (self.agent,)

    def __call__(self, traj: torch.Tensor, scene: GuidanceScene) -> torch.Tensor:
        adv = with_current(traj, scene, [self.agent])[:, 0]
        ego = with_current(traj, scene, [0])[:, 0]
        return ttc_lead(adv, ego, scene.dt, self.lead, self.lt, self.ld, self.v_min, self.form)


def ttc_threat(ego: torch.Tensor, others: torch.Tensor, dt: float, lead: int, lt: float, ld: float,
               v_min: float = 0.1) -> torch.Tensor:
    """Defender's TTC energy [B]: sum over neighbours of the mean over steps of exp(-(t_ca^2/2lt + d_ca^2/2ld)).

    ego [B, T+1, 2], others [B, N, T+1, 2]. The neighbour at step k + lead is paired with the ego at step k
    (the ego keeps clear of where the neighbour is going). The RAP cost itself, not its log: a defender
    should feel only the threats within the bandwidths - the log's constant pull would push it away from
    every car in view.
    """
    ve, vo = step_velocity(ego, dt)[:, None], step_velocity(others, dt)
    pe, po = ego[:, None, 1:], others[:, :, 1:]
    K = pe.shape[2] - lead
    if K < 1:
        raise ValueError(f"ttc_guard lead {lead} leaves no step of a {pe.shape[2]}-step horizon")
    t_ca, d_ca = closest_approach(po[:, :, lead:] - pe[:, :, :K], vo[:, :, lead:] - ve[:, :, :K], v_min)
    return torch.exp(-(t_ca ** 2 / (2 * lt) + d_ca ** 2 / (2 * ld))).mean(-1).sum(-1)


@dataclass
class TTCGuard(Stateless):
    """The ego's TTC guard against every neighbour's predicted row of its own sample (no roles, no identities).

    A speed-like energy (order 1: the samplers step in the velocities the waypoints integrate, so an answer to
    a threat at 3 s is braking from now on, not a kink at 3 s); `lateral` = False (default) lets the ego
    answer only along its path."""

    lead: int = 0
    lt: float = 4.0
    ld: float = 2.0
    v_min: float = 0.1
    lateral: bool = False
    rows: tuple[int, ...] = (0,)
    order = 1

    @property
    def tangential(self) -> bool:
        return not self.lateral

    def __post_init__(self) -> None:
        if self.lt <= 0 or self.ld <= 0 or self.v_min <= 0:
            raise ValueError("ttc_guard: lt, ld and v_min must be > 0")

    def __call__(self, traj: torch.Tensor, scene: GuidanceScene) -> torch.Tensor:
        others = neighbours(scene)
        if not others:
            return traj.new_zeros(traj.shape[0])
        ego = with_current(traj if self.lateral else along_path(traj, scene, [0]), scene, [0])[:, 0]
        return ttc_threat(ego, with_current(traj, scene, others), scene.dt, self.lead, self.lt, self.ld, self.v_min)
