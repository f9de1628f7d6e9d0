"""Vehicle parameters and the reference-point conventions (the architecture page in docs/, Contracts).

State arrays hold box centres. SUMO speaks front bumpers; the ego frame, the bicycle model and the
tracker speak rear axles. These helpers are the only place the offsets are applied.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class VehicleParams:
    """Defaults are nuPlan's ego (Chrysler Pacifica): nuplan-devkit, nuplan/common/actor_state/vehicle_parameters.py."""

    width: float = 2.297
    front_length: float = 4.049  # rear axle -> front bumper
    rear_length: float = 1.127  # rear axle -> rear bumper
    wheelbase: float = 3.089
    max_steer: float = 0.6  # rad
    max_steer_rate: float = 0.8  # rad/s
    max_accel: float = 3.0  # m/s^2
    max_decel: float = 7.0  # m/s^2 (positive number)

    @property
    def length(self) -> float:
        return self.front_length + self.rear_length

    @property
    def center_offset(self) -> float:
        """Distance from the rear axle forward to the box centre."""
        return 0.5 * (self.front_length - self.rear_length)


def center_to_front(x, y, heading, length):
    """Box centre -> front-bumper centre (SUMO's vehicle position)."""
    return x + 0.5 * length * np.cos(heading), y + 0.5 * length * np.sin(heading)


def front_to_center(x, y, heading, length):
    """Front-bumper centre (SUMO) -> box centre."""
    return x - 0.5 * length * np.cos(heading), y - 0.5 * length * np.sin(heading)


def center_to_rear_axle(x, y, heading, params: VehicleParams):
    d = params.center_offset
    return x - d * np.cos(heading), y - d * np.sin(heading)


def rear_axle_to_center(x, y, heading, params: VehicleParams):
    d = params.center_offset
    return x + d * np.cos(heading), y + d * np.sin(heading)


def sumo_angle_to_yaw(angle_deg):
    """SUMO navigational degrees (0 = north, clockwise) -> yaw in radians (0 = east, counter-clockwise)."""
    return np.arctan2(np.sin(np.radians(90.0 - angle_deg)), np.cos(np.radians(90.0 - angle_deg)))


def yaw_to_sumo_angle(yaw):
    return (90.0 - np.degrees(yaw)) % 360.0
