"""A vehicle driven from Python: its own true state, its LQR tracker, its push into SUMO, its ghost.

Every controlled vehicle - the ego, the stress adversary, any scripted agent - is one of these: it
follows world-frame rear-axle plans with LQR on a kinematic bicycle and pushes the resulting pose into
SUMO, which only echoes it. Who makes the plans is the caller's business (sumo_bridge.agents).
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


class ControlledVehicle:
    """The truth of one controlled vehicle (rear-axle bicycle state, last acceleration) and how it moves."""

    def __init__(self, external: ExternalVehicle | None, state: BicycleState, dt: float,
                 params: VehicleParams | None = None):
        """`external` None: a vehicle that exists only here (tests, offline tracking); nothing is pushed."""
        self.external, self.state, self.dt = external, state, dt
        self.params = params if params is not None else external.params
        self.tracker = LQRTracker(self.params, dt)
        self.accel = 0.0

    @property
    def id(self) -> str:
        return self.external.id

    @classmethod
    def take_over(cls, external: ExternalVehicle, states, dt: float) -> "ControlledVehicle":
        """Start from the vehicle's box-centre state in SUMO's read `states` (speed kept, steering 0)."""
        r = states.row(external.id)
        rx, ry = center_to_rear_axle(states.x[r], states.y[r], states.heading[r], external.params)
        return cls(external, BicycleState(float(rx), float(ry), float(states.heading[r]), float(states.speed[r]), 0.0),
                   dt)

    def center(self) -> tuple[float, float]:
        return rear_axle_to_center(self.state.x, self.state.y, self.state.heading, self.params)

    def advance(self, ref: Trajectory, age: float = 0.0) -> BicycleState:
        """One step of the tracker's command on the bicycle, along a rear-axle plan made `age` s ago."""
        self.accel, steer_rate = self.tracker.control(self.state, shift_plan(ref, age))
        self.state = bicycle_step(self.state, self.accel, steer_rate, self.dt, self.params)
        return self.state

    def follow(self, ref: Trajectory, age: float = 0.0) -> None:
        """advance, then push the new pose into SUMO (with the ghost while the body straddles a boundary)."""
        self.advance(ref, age)
        cx, cy = self.center()
        self.external.push(Pose(float(cx), float(cy), self.state.heading, self.state.speed, self.accel))

    def write_into(self, states) -> None:
        """Our state is the truth: SUMO's echo of the pushed pose is replaced by it, the row marked controlled."""
        try:
            row = states.row(self.id)
        except ValueError:  # not in the simulation this step
            return
        cx, cy = self.center()
        states.x[row], states.y[row] = cx, cy
        states.heading[row], states.speed[row], states.accel[row] = self.state.heading, self.state.speed, self.accel
        states.controlled[row] = True


def centers_to_rear_axle(traj: Trajectory, params: VehicleParams) -> Trajectory:
    """A plan of box centres (how the model describes neighbours) as the rear-axle plan the tracker follows."""
    rx, ry = center_to_rear_axle(np.asarray(traj.x), np.asarray(traj.y), np.asarray(traj.heading), params)
    return Trajectory(traj.t, rx, ry, traj.heading, traj.frame, traj.speed)
