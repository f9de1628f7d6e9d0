"""A snapshot of every vehicle at one instant, as arrays (box centres, world frame).

One per closed-loop step: SUMO's read, with the rows of the vehicles driven from Python replaced by
their own truth and marked in `controlled` (Waymax's is_controlled).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class VehicleStates:
    ids: list[str]
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    accel: np.ndarray
    length: np.ndarray
    width: np.ndarray
    controlled: np.ndarray = field(default=None)  # [N] bool: the row is a controlled vehicle's truth

    def __post_init__(self) -> None:
        if self.controlled is None:
            self.controlled = np.zeros(len(self.ids), bool)

    def __len__(self) -> int:
        return len(self.ids)

    def row(self, vid: str) -> int:
        return self.ids.index(vid)
