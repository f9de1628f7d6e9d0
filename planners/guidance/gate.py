"""The threat gate: guide a plan only when the plan the model would drive unguided is threatened.

A guided ego that guides every plan pays for it in nominal traffic (the defence on every frame took
comfort 92 -> 35 % and the No-Adv score 95 -> 86, with no threat in sight). The gate asks the cheaper question
first: the unguided sample (the plan an unguided ego would drive, and its own predictions of the neighbours)
is scored by the threat energies; below `threshold` that plan is driven as it is, above it the plan is guided,
and so is every plan for `hold_s` after the last threat (a defence that lets go the moment its own braking
has cleared the threat would toggle between two plans every 0.1 s).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch

from .composition import Weighted
from .energies.base import GuidanceScene


@dataclass
class Gate:
    energy: Weighted
    threshold: float
    hold_s: float = 1.0
    until: float = field(default=float("-inf"), init=False)  # obs time up to which plans are guided
    threat: float = field(default=0.0, init=False)  # the last plan's threat energy (for traces)

    def reset(self) -> None:
        self.until = float("-inf")
        self.energy.reset()

    def guide(self, sample: torch.Tensor, scene: GuidanceScene, time: float) -> bool:
        """Whether the plan at `time` is guided: sample [1, A, T, 4] in metres (ego frame) is its unguided one."""
        self.energy.update(scene)
        with torch.no_grad():
            self.threat = float(self.energy(sample, scene).sum())
        if self.threat > self.threshold:
            self.until = time + self.hold_s
        return time <= self.until + 1e-9
