"""LQR tracker in closed loop with the bicycle model, on references replanned every step as the bridge does."""
import math

import numpy as np
import pytest

from sumo_bridge.kinematics import BicycleState, bicycle_step
from sumo_bridge.controlled import ControlledVehicle
from sumo_bridge.tracker import LQRTracker
from sumo_bridge.trajectory import Trajectory
from sumo_bridge.vehicle import VehicleParams

P = VehicleParams()
DT = 0.1
HORIZON = np.arange(81) * DT  # planners' 8 s at 0.1 s


def _plan(pose_at, now, times=HORIZON, with_speed=False):
    """The world-frame reference the bridge would pass at `now`: the plan sampled from now on."""
    x, y, h, v = pose_at(now + times)
    return Trajectory(t=times.copy(), x=x, y=y, heading=h, frame="world", speed=v if with_speed else None)


def _arc(radius, speed):
    def pose_at(t):
        a = speed * t / radius
        return radius * np.sin(a), radius * (1.0 - np.cos(a)), a, np.full_like(t, speed)

    return pose_at


def _stop(v0, decel):
    t_stop = v0 / decel

    def pose_at(t):
        tc = np.minimum(t, t_stop)
        return v0 * tc - 0.5 * decel * tc * tc, np.zeros_like(t), np.zeros_like(t), v0 - decel * tc

    return pose_at


def _lane_change(speed, shift=3.5, duration=4.0, start=1.0):
    def lateral(t):
        u = np.clip((t - start) / duration, 0.0, 1.0)
        return shift * (10 * u**3 - 15 * u**4 + 6 * u**5), shift * (30 * u**2 - 60 * u**3 + 30 * u**4) / duration

    def pose_at(t):
        y, vy = lateral(t)
        return speed * t, y, np.arctan2(vy, speed), np.hypot(speed, vy)

    return pose_at, lateral


def _closed_loop(tracker, pose_at, state, steps, **plan_kw):
    states, commands = [state], []
    for k in range(steps):
        ref = _plan(pose_at, k * DT, **plan_kw)
        accel, steer_rate = tracker.control(states[-1], ref)
        commands.append((accel, steer_rate))
        states.append(bicycle_step(states[-1], accel, steer_rate, DT, P))
    return states, np.array(commands)


def _within_limits(commands, states):
    assert np.all(commands[:, 0] <= P.max_accel + 1e-12) and np.all(commands[:, 0] >= -P.max_decel - 1e-12)
    assert np.all(np.abs(commands[:, 1]) <= P.max_steer_rate + 1e-12)
    assert all(abs(s.steer) <= P.max_steer + 1e-12 for s in states)


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_converges_onto_a_curved_reference(side):
    radius, speed = 200.0, 25.0
    tracker = LQRTracker(P)
    # 1 m off the arc and heading 0.1 rad away from it (outside or inside), 2 m/s slow.
    start = BicycleState(x=0.0, y=-1.0 * side, heading=-0.1 * side, speed=23.0, steer=0.0)
    states, commands = _closed_loop(tracker, _arc(radius, speed), start, 50)
    lateral = np.array([radius - math.hypot(s.x, s.y - radius) for s in states])
    assert abs(lateral[-1]) < 0.2
    assert abs(states[-1].speed - speed) < 0.5
    assert states[-1].steer == pytest.approx(math.atan(P.wheelbase / radius), abs=0.005)  # on the arc's steering
    assert np.max(np.abs(lateral)) < 4.0  # converged, not by a wide detour
    _within_limits(commands, states)


def test_full_circle_with_wrapped_reference_headings():
    radius, speed = 30.0, 10.0
    arc = _arc(radius, speed)

    def pose_at(t):
        x, y, h, v = arc(t)
        return x, y, np.arctan2(np.sin(h), np.cos(h)), v  # as a planner reports them: jumps at +-pi

    start = BicycleState(0.0, 0.0, 0.0, speed, math.atan(P.wheelbase / radius))
    steps = int(2.2 * math.pi * radius / speed / DT)
    states, commands = _closed_loop(LQRTracker(P), pose_at, start, steps)
    lateral = np.array([radius - math.hypot(s.x, s.y - radius) for s in states])
    assert states[-1].heading > 2.0 * math.pi  # went round once
    assert np.max(np.abs(lateral)) < 0.05
    _within_limits(commands, states)


def test_low_speed_tight_curve_settles_in_about_the_same_time():
    radius, speed = 15.0, 5.0
    start = BicycleState(x=0.0, y=-0.5, heading=0.0, speed=speed, steer=math.atan(P.wheelbase / radius))
    states, commands = _closed_loop(LQRTracker(P), _arc(radius, speed), start, 60)
    lateral = np.array([radius - math.hypot(s.x, s.y - radius) for s in states])
    assert np.all(np.abs(lateral[40:]) < 0.05)  # settled within 4 s at 5 m/s as on the highway
    _within_limits(commands, states)


def test_lateral_response_is_the_same_at_every_speed():
    """Weights in physical units: an offset decays on the same time course in town and on the highway."""

    def response(speed):
        def pose_at(t):
            return speed * t, np.zeros_like(t), np.zeros_like(t), np.full_like(t, speed)

        states, commands = _closed_loop(LQRTracker(P), pose_at, BicycleState(0.0, 0.5, 0.0, speed, 0.0), 60)
        _within_limits(commands, states)
        return np.array([s.y for s in states])

    town, highway = response(5.0), response(30.0)
    assert np.max(np.abs(town - highway)) < 0.03
    for y in (town, highway):
        assert np.all(np.abs(y[40:]) < 0.02) and np.min(y) > -0.03  # settled by 4 s, no overshoot


def test_follows_a_stop_without_reversing_or_oscillating():
    v0, decel = 15.0, 2.0
    stop_x = v0 * v0 / (2.0 * decel)  # 56.25 m, reached at 7.5 s
    pose_at = _stop(v0, decel)
    states, commands = _closed_loop(LQRTracker(P), pose_at, BicycleState(0.0, 0.0, 0.0, v0, 0.0), 150)
    x = np.array([s.x for s in states])
    v = np.array([s.speed for s in states])
    ref_v = pose_at(np.arange(len(states)) * DT)[3]
    assert np.all(np.abs(v[:70] - ref_v[:70]) < 0.3)  # follows the deceleration
    assert np.all(np.diff(x) >= 0.0)  # never backwards
    assert v[-1] == 0.0 and abs(x[-1] - stop_x) < 0.5
    first_stop = int(np.argmax(v == 0.0))
    assert first_stop * DT < 9.0
    assert np.all(v[first_stop:] == 0.0)  # once stopped, stays stopped: no creeping, no restart
    assert np.all(commands[first_stop:, 0] == 0.0)  # and no brake/throttle chatter
    assert np.all(commands[:, 0] <= 1e-9)  # a braking plan never asks for throttle


def test_stopped_vehicle_stays_put_on_a_jittery_stopped_plan():
    rng = np.random.default_rng(0)
    tracker = LQRTracker(P)
    vehicle = ControlledVehicle(None, BicycleState(10.0, 5.0, 0.3, 0.0, 0.0), DT, params=P)
    for _ in range(100):
        state = vehicle.state
        n = len(HORIZON)
        ref = Trajectory(
            t=HORIZON, x=10.0 + rng.normal(0, 0.02, n), y=5.0 + rng.normal(0, 0.02, n),
            heading=0.3 + rng.normal(0, 0.005, n), frame="world",
        )
        accel, _ = tracker.control(state, ref)
        assert accel == 0.0
        state = vehicle.advance(ref)
    assert state.speed == 0.0 and (state.x, state.y) == (10.0, 5.0)


def test_starts_from_rest():
    accel = 1.5

    def pose_at(t):
        return 0.5 * accel * t * t, np.zeros_like(t), np.zeros_like(t), accel * t

    states, commands = _closed_loop(LQRTracker(P), pose_at, BicycleState(0.0, 0.0, 0.0, 0.0, 0.0), 40)
    assert states[-1].speed == pytest.approx(accel * 4.0, abs=0.3)
    assert states[-1].x == pytest.approx(0.5 * accel * 16.0, abs=1.0)


def test_lane_change_is_followed_with_bounded_lateral_acceleration():
    speed = 20.0
    pose_at, lateral = _lane_change(speed)
    states, commands = _closed_loop(LQRTracker(P), pose_at, BicycleState(0.0, 0.0, 0.0, speed, 0.0), 100)
    x = np.array([s.x for s in states])
    y = np.array([s.y for s in states])
    a_lat = np.array([s.speed**2 * math.tan(s.steer) / P.wheelbase for s in states])
    ref_peak = 5.7735 * 3.5 / 4.0**2  # the quintic's peak lateral acceleration, 1.26 m/s^2
    assert np.max(np.abs(a_lat)) < 1.5 * ref_peak
    assert np.max(np.abs(y - lateral(x / speed)[0])) < 0.3  # tracks the shape along the way
    assert np.max(y) < 3.5 + 0.15 and abs(y[-1] - 3.5) < 0.05
    _within_limits(commands, states)


@pytest.mark.parametrize("with_speed", [False, True])
def test_given_speed_profile_or_point_spacing_agree(with_speed):
    states, _ = _closed_loop(
        LQRTracker(P), _stop(12.0, 1.5), BicycleState(0.0, 0.0, 0.0, 12.0, 0.0), 120, with_speed=with_speed
    )
    assert states[-1].speed == 0.0 and abs(states[-1].x - 48.0) < 0.5


def test_short_references_hold_speed_and_curvature():
    tracker = LQRTracker(P)
    radius, speed = 50.0, 10.0
    pose_at = _arc(radius, speed)
    start = BicycleState(0.0, 0.0, 0.0, speed, math.atan(P.wheelbase / radius))
    for times in (np.array([0.0, 0.1]), np.array([0.1, 0.2, 0.3]), np.array([0.0, 0.5])):
        states, commands = _closed_loop(tracker, pose_at, start, 60, times=times)
        lateral = radius - math.hypot(states[-1].x, states[-1].y - radius)
        assert abs(lateral) < 0.1 and abs(states[-1].speed - speed) < 0.1
        _within_limits(commands, states)


def test_commands_are_clipped_far_from_the_plan():
    tracker = LQRTracker(P)
    ref = _plan(_arc(30.0, 20.0), 0.0)
    for state in (
        BicycleState(0.0, -10.0, -1.0, 0.5, 0.59),  # wants more left steering than is left
        BicycleState(0.0, 10.0, 1.0, 40.0, -0.59),  # and more right
        BicycleState(50.0, 50.0, 3.0, 5.0, 0.0),
    ):
        accel, steer_rate = tracker.control(state, ref)
        assert -P.max_decel <= accel <= P.max_accel
        assert abs(steer_rate) <= P.max_steer_rate
        assert abs(state.steer + steer_rate * DT) <= P.max_steer + 1e-12  # never pushes past the stop
        assert state.speed + accel * DT >= -1e-12


def test_rejects_an_ego_frame_plan():
    ref = Trajectory(t=HORIZON, x=HORIZON * 10.0, y=0 * HORIZON, heading=0 * HORIZON, frame="ego")
    with pytest.raises(ValueError):
        LQRTracker(P).control(BicycleState(0.0, 0.0, 0.0, 10.0, 0.0), ref)


def test_a_bend_asked_for_at_speed_is_taken_within_the_lateral_acceleration_limit():
    """A 10 m radius turn planned at 8 m/s (6.4 m/s^2 sideways): the tracker slows before and through it to what
    4 m/s^2 allows (6.3 m/s) and stays on the arc; the same turn planned at 5 m/s is driven as planned."""
    radius = 10.0
    tracker = LQRTracker(P)
    for speed, slowed in ((8.0, True), (5.0, False)):
        start = BicycleState(0.0, 0.0, 0.0, speed, math.atan(P.wheelbase / radius))
        states, commands = _closed_loop(tracker, _arc(radius, speed), start, 40)
        lat = [s.speed ** 2 * math.tan(s.steer) / P.wheelbase for s in states[10:]]
        lateral = np.array([radius - math.hypot(s.x, s.y - radius) for s in states])
        if slowed:
            assert max(lat) < tracker.max_lat_accel + 0.3 and states[-1].speed < 6.6
        else:
            assert abs(states[-1].speed - speed) < 0.05  # far below the limit: untouched
        assert np.max(np.abs(lateral)) < 0.5
        _within_limits(commands, states)
