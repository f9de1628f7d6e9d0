"""A vehicle that follows world-frame plans: LQR on a kinematic bicycle, its pose pushed into SUMO.

The ego's loop and the adversary both drive this way; SUMO only echoes the pose it is given.
"""
from __future__ import annotations

import numpy as np

from .external import ExternalVehicle, Pose
from .kinematics import BicycleState, bicycle_step
from .tracker import LQRTracker
from .trajectory import Trajectory
from .vehicle import VehicleParams, center_to_rear_axle, rear_axle_to_center


def params_for_size(length: float, width: float) -> VehicleParams:
    """Bicycle parameters for a SUMO vehicle of this size (nuPlan ego proportions)."""
    ref = VehicleParams()
    k = length / ref.length
    return VehicleParams(width=width, front_length=ref.front_length * k, rear_length=ref.rear_length * k,
                         wheelbase=ref.wheelbase * k)


def shift_plan(traj: Trajectory, age: float) -> Trajectory:
    """The part of a world-frame plan made `age` seconds ago that lies ahead of now."""
    if age <= 0:
        return traj
    keep = traj.t >= age - 1e-9
    if keep.sum() < 2:
        keep[-2:] = True
    return Trajectory(traj.t[keep] - age, traj.x[keep], traj.y[keep], traj.heading[keep], "world",
                      None if traj.speed is None else traj.speed[keep])


class TrackedVehicle:
    def __init__(self, external: ExternalVehicle, state: BicycleState, dt: float):
        self.external, self.state, self.dt = external, state, dt
        self.params = external.params
        self.tracker = LQRTracker(self.params, dt)
        self.accel = 0.0

    @classmethod
    def from_center(cls, external: ExternalVehicle, x: float, y: float, heading: float, speed: float,
                    dt: float) -> "TrackedVehicle":
        rx, ry = center_to_rear_axle(x, y, heading, external.params)
        return cls(external, BicycleState(float(rx), float(ry), float(heading), float(speed), 0.0), dt)

    def center(self) -> tuple[float, float]:
        return rear_axle_to_center(self.state.x, self.state.y, self.state.heading, self.params)

    def follow(self, ref: Trajectory, age: float = 0.0) -> None:
        """One step along a rear-axle world-frame plan made `age` s ago; pushes the new pose into SUMO."""
        self.accel, steer_rate = self.tracker.control(self.state, shift_plan(ref, age))
        self.state = bicycle_step(self.state, self.accel, steer_rate, self.dt, self.params)
        cx, cy = self.center()
        self.external.push(Pose(float(cx), float(cy), self.state.heading, self.state.speed, self.accel))

    def write_into(self, states, row: int) -> None:
        """Our state is the truth; SUMO's echo of the pushed pose is replaced by it."""
        cx, cy = self.center()
        states.x[row], states.y[row] = cx, cy
        states.heading[row], states.speed[row], states.accel[row] = self.state.heading, self.state.speed, self.accel


def centers_to_rear_axle(traj: Trajectory, params: VehicleParams) -> Trajectory:
    """A plan of box centres (how the model describes neighbours) as the rear-axle plan the tracker follows."""
    rx, ry = center_to_rear_axle(np.asarray(traj.x), np.asarray(traj.y), np.asarray(traj.heading), params)
    return Trajectory(traj.t, rx, ry, traj.heading, traj.frame, traj.speed)
