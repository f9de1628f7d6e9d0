"""Kinematic bicycle model: exact circles, limits, no reversing."""
import math

import numpy as np
import pytest

from sumo_bridge.kinematics import BicycleState, bicycle_step, yaw_rate
from sumo_bridge.vehicle import VehicleParams

P = VehicleParams()


def _rollout(state, accel, steer_rate, dt, steps, params=P):
    states = [state]
    for _ in range(steps):
        states.append(bicycle_step(states[-1], accel, steer_rate, dt, params))
    return states


@pytest.mark.parametrize("steer, speed, dt", [(0.3, 10.0, 0.1), (0.05, 25.0, 0.1), (0.55, 3.0, 0.5)])
def test_constant_steer_traces_the_analytic_circle(steer, speed, dt):
    radius = P.wheelbase / math.tan(steer)
    start = BicycleState(x=5.0, y=-3.0, heading=0.4, speed=speed, steer=steer)
    steps = int(math.ceil(2.0 * math.pi * radius / speed / dt))  # a full turn
    states = _rollout(start, 0.0, 0.0, dt, steps)
    cx, cy = start.x - radius * math.sin(start.heading), start.y + radius * math.cos(start.heading)
    r = np.array([math.hypot(s.x - cx, s.y - cy) for s in states])
    assert np.all(np.abs(r - radius) < 0.01 * radius)
    assert states[-1].heading - start.heading >= 2.0 * math.pi  # really went all the way round
    # Arc length travelled equals speed * time: heading grows at exactly v / R.
    assert states[-1].heading - start.heading == pytest.approx(speed * steps * dt / radius, rel=1e-9)


def test_steering_ramp_is_integrated_to_second_order():
    start = BicycleState(0.0, 0.0, 0.0, 15.0, 0.0)

    def end(dt):
        return _rollout(start, 1.0, 0.2, dt, int(round(2.0 / dt)))[-1]

    fine = end(0.0005)

    def error(dt):
        s = end(dt)
        return math.hypot(s.x - fine.x, s.y - fine.y)

    assert error(0.1) < 0.03  # over 32 m while steering from 0 to 0.4 rad
    assert 3.5 < error(0.1) / error(0.05) < 4.5  # halving dt quarters the error
    coarse = end(0.1)
    assert coarse.steer == pytest.approx(0.4) and coarse.speed == pytest.approx(17.0)


def test_straight_line_with_constant_accel_is_exact():
    s = _rollout(BicycleState(0.0, 0.0, 0.0, 4.0, 0.0), 2.0, 0.0, 0.1, 30)[-1]
    assert s.x == pytest.approx(4.0 * 3.0 + 0.5 * 2.0 * 9.0, abs=1e-9)
    assert s.y == pytest.approx(0.0, abs=1e-12) and s.speed == pytest.approx(10.0)


def test_inputs_are_clipped_to_the_limits():
    start = BicycleState(0.0, 0.0, 0.0, 10.0, 0.0)
    up = bicycle_step(start, 100.0, 100.0, 0.1, P)
    assert up.speed == pytest.approx(10.0 + P.max_accel * 0.1)
    assert up.steer == pytest.approx(P.max_steer_rate * 0.1)
    down = bicycle_step(start, -100.0, -100.0, 0.1, P)
    assert down.speed == pytest.approx(10.0 - P.max_decel * 0.1)
    assert down.steer == pytest.approx(-P.max_steer_rate * 0.1)
    # Holding full steering rate saturates the angle at max_steer, on both sides.
    left = _rollout(start, 0.0, 5.0, 0.1, 30)
    right = _rollout(start, 0.0, -5.0, 0.1, 30)
    assert max(s.steer for s in left) == pytest.approx(P.max_steer)
    assert min(s.steer for s in right) == pytest.approx(-P.max_steer)
    assert all(abs(b.steer - a.steer) <= P.max_steer_rate * 0.1 + 1e-12 for a, b in zip(left, left[1:]))


def test_hard_braking_stops_without_reversing():
    v0 = 5.0
    states = _rollout(BicycleState(0.0, 0.0, 0.0, v0, 0.0), -100.0, 0.0, 0.1, 30)
    speeds = np.array([s.speed for s in states])
    xs = np.array([s.x for s in states])
    assert np.all(speeds >= 0.0) and speeds[-1] == 0.0
    assert np.all(np.diff(xs) >= 0.0)
    assert xs[-1] == pytest.approx(v0 * v0 / (2.0 * P.max_decel), abs=1e-9)  # exact stopping distance
    # Braking at a standstill keeps it there.
    assert bicycle_step(states[-1], -7.0, 0.0, 0.1, P).x == xs[-1]


def test_yaw_rate_matches_the_heading_change():
    state = BicycleState(0.0, 0.0, 1.0, 12.0, 0.1)
    nxt = bicycle_step(state, 0.0, 0.0, 0.1, P)
    assert yaw_rate(state, P) == pytest.approx((nxt.heading - state.heading) / 0.1)
    assert yaw_rate(state, P) == pytest.approx(12.0 * math.tan(0.1) / P.wheelbase)
    assert yaw_rate(BicycleState(0.0, 0.0, 0.0, 0.0, 0.5), P) == 0.0
