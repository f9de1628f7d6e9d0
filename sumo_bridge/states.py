"""A snapshot of every vehicle at one instant, as arrays (box centres, world frame)."""
from __future__ import annotations

from dataclasses import dataclass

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

    def __len__(self) -> int:
        return len(self.ids)

    def row(self, vid: str) -> int:
        return self.ids.index(vid)
