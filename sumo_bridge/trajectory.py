"""The Trajectory contract between planners and the bridge."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from .frames import into_frame, out_of_frame

Frame = Literal["ego", "world"]


@dataclass
class Trajectory:
    """Poses of a vehicle's rear axle at times `t` (seconds from now, increasing).

    Planners return 8 s at 0.1 s in the ego frame by default; the bridge accepts any length >= 2.
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    frame: Frame = "ego"
    speed: np.ndarray | None = None

    def validate(self) -> None:
        """Raise ValueError when the trajectory cannot be tracked (the bridge then falls back)."""
        arrays = [self.t, self.x, self.y, self.heading] + ([self.speed] if self.speed is not None else [])
        shapes = {np.shape(a) for a in arrays}
        if len(shapes) != 1 or len(shapes.pop()) != 1:
            raise ValueError("trajectory arrays must be 1-D and of equal length")
        if len(self.t) < 2:
            raise ValueError("trajectory needs at least 2 points")
        if not all(np.all(np.isfinite(a)) for a in arrays):
            raise ValueError("trajectory holds NaN or inf")
        if np.any(np.diff(self.t) <= 0):
            raise ValueError("trajectory times must increase")
        if self.frame not in ("ego", "world"):
            raise ValueError(f"unknown trajectory frame {self.frame!r}")

    def to_world(self, origin_x: float, origin_y: float, origin_heading: float) -> "Trajectory":
        """Express an ego-frame trajectory in the world frame given the ego rear-axle pose."""
        if self.frame == "world":
            return self
        x, y = out_of_frame(self.x, self.y, origin_x, origin_y, np.cos(origin_heading), np.sin(origin_heading))
        return Trajectory(
            t=self.t,
            x=x,
            y=y,
            heading=self.heading + origin_heading,
            frame="world",
            speed=self.speed,
        )

    def to_ego(self, origin_x: float, origin_y: float, origin_heading: float) -> "Trajectory":
        """Express a world-frame trajectory in the ego frame of the given rear-axle pose."""
        if self.frame == "ego":
            return self
        x, y = into_frame(self.x, self.y, origin_x, origin_y, np.cos(origin_heading), np.sin(origin_heading))
        return Trajectory(
            t=self.t,
            x=x,
            y=y,
            heading=self.heading - origin_heading,
            frame="ego",
            speed=self.speed,
        )
