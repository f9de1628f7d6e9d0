"""Kinematic bicycle model about the rear axle, the plant that executes every external vehicle's plan.

The rear axle is the reference point because there the model has no side slip: the velocity points along
the heading, so x' = v cos h, y' = v sin h, h' = v tan(delta) / wheelbase, v' = a, delta' = steer_rate.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .vehicle import VehicleParams


@dataclass
class BicycleState:
    """Rear-axle pose, speed (m/s, never negative) and front-wheel steering angle (rad, left positive).

    `heading` is left unwrapped so that it stays continuous along a run; consumers wrap differences.
    """

    x: float
    y: float
    heading: float
    speed: float = 0.0
    steer: float = 0.0


def yaw_rate(state: BicycleState, params: VehicleParams) -> float:
    """Yaw rate (rad/s) the model has at `state`: v tan(delta) / wheelbase."""
    return state.speed * math.tan(state.steer) / params.wheelbase


def clip_inputs(accel: float, steer_rate: float, params: VehicleParams) -> tuple[float, float]:
    """Clip (accel, steer_rate) to the vehicle's limits; one place so tracker and model agree."""
    accel = min(max(accel, -params.max_decel), params.max_accel)
    steer_rate = min(max(steer_rate, -params.max_steer_rate), params.max_steer_rate)
    return accel, steer_rate


def bicycle_step(
    state: BicycleState, accel: float, steer_rate: float, dt: float, params: VehicleParams
) -> BicycleState:
    """Advance `state` by `dt` under (accel, steer_rate), both clipped to `params` limits.

    Integration is exact in the travelled distance (the speed ramp stops at 0: no reversing) and moves the
    axle along a circular arc whose curvature is that of the mid-step steering angle. With a constant
    steering angle this is the exact solution, so the turning radius is wheelbase / tan(delta) at any dt;
    with a steering ramp the error is second order in dt.
    """
    accel, steer_rate = clip_inputs(accel, steer_rate, params)
    steer1 = min(max(state.steer + steer_rate * dt, -params.max_steer), params.max_steer)

    v0 = state.speed
    v1 = v0 + accel * dt
    if v1 >= 0.0:
        dist = (v0 + 0.5 * accel * dt) * dt
    else:  # brakes to a standstill inside the step and stays there
        dist = v0 * v0 / (-2.0 * accel)
        v1 = 0.0

    kappa = math.tan(0.5 * (state.steer + steer1)) / params.wheelbase
    dh = kappa * dist
    half = 0.5 * dh
    # Chord of the arc: length dist * sin(half) / half, direction heading + half.
    chord = dist if abs(half) < 1e-9 else dist * math.sin(half) / half
    direction = state.heading + half
    return BicycleState(
        x=state.x + chord * math.cos(direction),
        y=state.y + chord * math.sin(direction),
        heading=state.heading + dh,
        speed=v1,
        steer=steer1,
    )


def bicycle_step_many(x, y, heading, speed, steer, accel, steer_rate, dt: float, params: VehicleParams):
    """`bicycle_step` for many vehicles at once (arrays [P]; one vehicle type): the same integration, the same
    clipping. Returns (x, y, heading, speed, steer) arrays."""
    import numpy as np

    accel = np.clip(accel, -params.max_decel, params.max_accel)
    steer_rate = np.clip(steer_rate, -params.max_steer_rate, params.max_steer_rate)
    steer1 = np.clip(steer + steer_rate * dt, -params.max_steer, params.max_steer)
    v1 = speed + accel * dt
    stops = v1 < 0.0  # brakes to a standstill inside the step and stays there
    with np.errstate(divide="ignore", invalid="ignore"):
        dist = np.where(stops, speed * speed / np.where(stops, -2.0 * accel, 1.0), (speed + 0.5 * accel * dt) * dt)
    v1 = np.where(stops, 0.0, v1)
    kappa = np.tan(0.5 * (steer + steer1)) / params.wheelbase
    dh = kappa * dist
    half = 0.5 * dh
    small = np.abs(half) < 1e-9
    chord = np.where(small, dist, dist * np.sin(half) / np.where(small, 1.0, half))
    direction = heading + half
    return x + chord * np.cos(direction), y + chord * np.sin(direction), heading + dh, v1, steer1
