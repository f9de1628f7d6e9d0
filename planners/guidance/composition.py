"""Composing energies: weighted sums, and sequences whose stages switch on a latched condition.

Both are energies themselves (rows, update, reset, __call__), so compositions nest. A sequence moves to
its next stage once the switch condition holds on the current state; it never goes back (one-shot).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

import torch

if TYPE_CHECKING:  # energies import this module (combined), so only for type hints
    from .energies.base import Energy, GuidanceScene

Condition = Callable[["GuidanceScene"], bool]


@dataclass
class Weighted:
    terms: "list[tuple[float, Energy]]"

    @property
    def rows(self) -> tuple[int, ...]:
        return tuple(sorted({r for _, e in self.terms for r in e.rows}))

    @property
    def active(self) -> bool:
        return any(getattr(e, "active", True) for _, e in self.terms)

    @property
    def order(self) -> int:
        """1 if any term is a velocity-level energy (samplers then step in velocities)."""
        return max((getattr(e, "order", 0) for _, e in self.terms), default=0)

    def by_order(self) -> "list[tuple[tuple[int, bool], Weighted]]":
        """The terms grouped by how their steps are taken: (order, tangential). A position energy with a gradient
        on every waypoint (lane keeping) stepped in velocities integrates T gradients into a lateral overshoot;
        a tangential one (the ego defence) moves each waypoint along its own path only."""
        key = lambda e: (getattr(e, "order", 0), bool(getattr(e, "tangential", False)))  # noqa: E731
        keys = sorted({key(e) for _, e in self.terms})
        return [(k, Weighted([(w, e) for w, e in self.terms if key(e) == k])) for k in keys]

    def update(self, scene: GuidanceScene) -> None:
        for _, e in self.terms:
            e.update(scene)

    def reset(self) -> None:
        for _, e in self.terms:
            e.reset()

    def __call__(self, traj: torch.Tensor, scene: GuidanceScene) -> torch.Tensor:
        out = traj.new_zeros(traj.shape[0])
        for w, e in self.terms:
            out = out + w * e(traj, scene)
        return out


@dataclass
class Sequence:
    """stages[i] is active until switches[i](scene) first holds, then stages[i + 1]."""

    stages: "list[Energy]"
    switches: "list[Condition]"
    stage: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        if len(self.switches) != len(self.stages) - 1:
            raise ValueError("a sequence needs one switch condition between each pair of stages")

    @property
    def rows(self) -> tuple[int, ...]:
        return tuple(sorted({r for e in self.stages for r in e.rows}))

    @property
    def active(self) -> bool:
        return getattr(self.stages[self.stage], "active", True)

    def update(self, scene: GuidanceScene) -> None:
        while self.stage < len(self.switches) and self.switches[self.stage](scene):
            self.stage += 1
        self.stages[self.stage].update(scene)

    def reset(self) -> None:
        self.stage = 0
        for e in self.stages:
            e.reset()

    def __call__(self, traj: torch.Tensor, scene: GuidanceScene) -> torch.Tensor:
        return self.stages[self.stage](traj, scene)
