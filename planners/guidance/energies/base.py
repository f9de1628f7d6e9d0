"""What every energy sees: the sampled trajectories in metres and the scene they were sampled in.

An energy is an object with `rows` (the agent rows its gradient may move), `update(scene)` (evaluates its
triggers on the *current* state, once per plan, so a one-shot trigger latches across replanning steps),
`reset()` and `__call__(traj, scene) -> [B]`. The maths lives in pure functions beside each class.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import torch

from ..geometry import SceneMap

DT = 0.1
EPS = 1e-6


@dataclass
class GuidanceScene:
    """One scene, ego frame, metres. Row 0 is the ego (reference: rear axle), rows 1.. neighbours (box centre)."""

    current: torch.Tensor  # [A, 4] x, y, cos, sin
    velocity: torch.Tensor  # [A, 2]
    agent_mask: torch.Tensor  # [A] bool
    length: torch.Tensor  # [A]
    width: torch.Tensor  # [A]
    map: SceneMap | None = None
    dt: float = DT
    center_offset: torch.Tensor = field(default=None)  # [A] reference point -> box centre along the heading

    def __post_init__(self) -> None:
        if self.center_offset is None:
            self.center_offset = torch.zeros_like(self.length)
        self._arrays: dict[str, np.ndarray] | None = None

    def arrays(self) -> dict[str, np.ndarray]:
        """current, length, width, center_offset (float64) and agent_mask as numpy, made once: the analytic
        gradients read them at every guided step (a torch conversion each costs more than their arithmetic)."""
        if self._arrays is None:
            self._arrays = {k: getattr(self, k).double().numpy() for k in ("current", "length", "width",
                                                                            "center_offset")}
            self._arrays["agent_mask"] = self.agent_mask.numpy().astype(bool)
        return self._arrays

    @property
    def speed(self) -> torch.Tensor:
        return self.velocity.norm(dim=-1)

    def to(self, dtype) -> "GuidanceScene":
        m = None
        if self.map is not None:
            src = self.map

            def edges():
                return None if src.edges is None else src.edges.to(dtype)

            m = SceneMap(src.lanes.to(dtype), src.ego_lane.to(dtype), edges, src.path_of)
        return GuidanceScene(self.current.to(dtype), self.velocity.to(dtype), self.agent_mask, self.length.to(dtype),
                     self.width.to(dtype), m, self.dt, self.center_offset.to(dtype))

    def require_map(self, who: str) -> SceneMap:
        if self.map is None:
            raise ValueError(f"the {who} energy needs lane geometry (a LaneMap or the observation's lanes)")
        return self.map


class Energy(Protocol):
    rows: tuple[int, ...]

    def __call__(self, traj: torch.Tensor, scene: GuidanceScene) -> torch.Tensor: ...

    def update(self, scene: GuidanceScene) -> None: ...

    def reset(self) -> None: ...


class Stateless:
    """Mixin for energies without triggers."""

    def update(self, scene: GuidanceScene) -> None:  # noqa: D401 - nothing to latch
        return None

    def reset(self) -> None:
        return None

    @property
    def active(self) -> bool:
        return True


@dataclass
class OneShot:
    """Latches once its condition is met; stays active until reset (the paper's one-shot triggers)."""

    fired: bool = False

    def check(self, condition: bool) -> bool:
        self.fired = self.fired or bool(condition)
        return self.fired


def longitudinal_gap(scene: GuidanceScene, agent: int) -> float:
    """Adversary minus ego position along the ego heading (ego-anchor frame x; the ego sits at 0)."""
    return float(scene.current[agent, 0] - scene.current[0, 0])


class Triggered:
    """Mixin for one-agent energies that act once their one-shot `trigger` has fired."""

    agent: int
    trigger: OneShot

    @property
    def rows(self) -> tuple[int, ...]:
        return (self.agent,)

    @property
    def active(self) -> bool:
        return self.trigger.fired


def with_current(traj: torch.Tensor, scene: GuidanceScene, rows) -> torch.Tensor:
    """Positions [B, R, T+1, 2] of the selected rows with the current position prepended (k = 0)."""
    rows = list(rows)
    cur = scene.current[rows, :2].to(traj)
    return torch.cat([cur[None, :, None].expand(traj.shape[0], -1, 1, -1), traj[:, rows, :, :2]], dim=2)


def along_path(traj: torch.Tensor, scene: GuidanceScene, rows) -> torch.Tensor:
    """traj with the rows' waypoints free to move only along their own path: the gradient of an energy of the
    result is the tangential part of the original's (headings from the waypoints, detached). A defender
    that answers a threat by braking or speeding up, never by swerving off its lane (the lane energy keeps
    the lateral)."""
    rows = list(rows)
    h = unit_headings(traj, scene, rows).detach()
    p = traj[:, rows, :, :2]
    p0 = p.detach()
    moved = p0 + ((p - p0) * h).sum(-1, keepdim=True) * h
    return traj.index_copy(1, torch.as_tensor(rows), torch.cat([moved, traj[:, rows, :, 2:]], -1))


def step_velocity(pos: torch.Tensor, dt: float) -> torch.Tensor:
    """Backward-difference velocities [..., T, 2] of positions [..., T+1, 2]: v(k) = (p(k) - p(k-1)) / dt."""
    return (pos[..., 1:, :] - pos[..., :-1, :]) / dt


def smooth_norm(v: torch.Tensor) -> torch.Tensor:
    """|v| with a finite gradient at v = 0 (a standing vehicle must not give NaN)."""
    return torch.sqrt((v ** 2).sum(-1) + EPS)


def headings_from_positions(pos: torch.Tensor, first: torch.Tensor, min_step: float = 0.05) -> torch.Tensor:
    """Unit headings [..., T, 2] along positions [..., T+1, 2]; where a step is shorter than min_step the
    previous heading is kept (a standing vehicle keeps its direction). `first` [..., 2] seeds k = 0.

    Vectorised: "keep the previous heading" is a gather at the last long step so far (a running max over the
    indices of long steps), which gives the same values and gradients as a loop over k without T Python ops.
    """
    d = pos[..., 1:, :] - pos[..., :-1, :]
    n = d.norm(dim=-1, keepdim=True)
    unit = d / n.clamp(min=1e-9)
    last = last_valid_index(n[..., 0] > min_step)  # [..., T], -1 before the first long step
    seeded = torch.cat([first[..., None, :].expand_as(unit[..., :1, :]), unit], dim=-2)  # 0 = `first`
    return seeded.gather(-2, (last + 1)[..., None].expand(*last.shape, unit.shape[-1]))


def last_valid_index(ok: torch.Tensor) -> torch.Tensor:
    """[..., T] index of the last True at or before each k along the last axis, -1 where there is none yet."""
    idx = torch.arange(ok.shape[-1], device=ok.device).expand_as(ok)
    return torch.where(ok, idx, torch.full_like(idx, -1)).cummax(-1).values


def unit_headings(traj: torch.Tensor, scene: GuidanceScene, rows, from_positions: bool = True) -> torch.Tensor:
    """[B, R, T, 2] headings of the selected rows: by default the direction of the waypoints (what the samplers
    write back after guidance, so an energy's gradient sees how moving a point turns the body)."""
    rows = list(rows)
    if from_positions:
        first = scene.current[rows, 2:4].to(traj)[None].expand(traj.shape[0], -1, -1)
        return headings_from_positions(with_current(traj, scene, rows), first)
    h = traj[:, rows, :, 2:4]
    return h / h.norm(dim=-1, keepdim=True).clamp(min=1e-6)


def box_centres(traj: torch.Tensor, scene: GuidanceScene, rows, h: torch.Tensor | None = None) -> torch.Tensor:
    """Box centres [B, R, T, 2] of the selected rows (the ego's reference is its rear axle)."""
    rows = list(rows)
    h = unit_headings(traj, scene, rows) if h is None else h
    off = scene.center_offset[rows].to(traj)[None, :, None, None]
    return traj[:, rows, :, :2] + off * h


def coverage_circles(traj: torch.Tensor, scene: GuidanceScene, rows, n: int = 3,
                     heading_grad: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """PLUTO coverage circles: centres [B, R, T, n, 2] spread over the body, radii [R] (PLUTO: Cheng et al., 2024).

    radius = sqrt(W^2 + (L/n)^2)/2 - 0.2 m, centres at the box centre + (i - (n-1)/2) L/n along the heading
    (the direction of the waypoints, as the samplers write it back).
    """
    rows = list(rows)
    h = unit_headings(traj, scene, rows)
    if not heading_grad:  # the body translates with its waypoint; turning it by moving neighbours zig-zags
        h = h.detach()
    centre = box_centres(traj, scene, rows, h)
    L, W = scene.length[rows].to(traj), scene.width[rows].to(traj)
    k = torch.arange(n, dtype=traj.dtype) - (n - 1) / 2.0
    offs = (L[:, None] / n) * k[None]  # [R, n]
    centres = centre[..., None, :] + offs[None, :, None, :, None] * h[..., None, :]
    radius = torch.sqrt(W ** 2 + (L / n) ** 2) / 2.0 - 0.2
    return centres, radius
