"""nuPlan metric parity: hand-built run logs whose expected values follow from nuplan-devkit's definitions
(nuplan/planning/metrics/). No SUMO, no map."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import savgol_filter

from scenarios.metrics import (
    METRICS_VERSION,
    CollisionResult,
    comfort,
    comfort_signals,
    driving_direction_compliance,
    no_at_fault_collisions,
    speed_limit_compliance,
    time_to_collision,
    ttc_within_bound,
)
from scenarios.metrics.ttc import projection_times
from tests.test_metrics import DT, EGO, in_lane, make_log, straddling, track

NO_COLLISIONS = CollisionResult(value=1.0, collisions=[])  # the projection alone: the old TTC


def test_metrics_version_is_bumped():
    assert METRICS_VERSION == 2


# ---------------------------------------------------------------- TTC at an at-fault collision
def _sideswipe(T=40):
    """A car alongside at the ego's speed drifting into its left side at 1 m/s: never a projected
    overlap (both project straight along x), an active-lateral collision once the boxes touch."""
    ego = track(T, 0.0, 0.0, speed=10.0)
    side = track(T, -1.0, 3.0, speed=10.0)
    side["y"] = 3.0 - 1.0 * np.arange(T) * DT
    return make_log(ego, side)


def test_lateral_at_fault_collision_sets_ttc_zero_and_fails_the_bound():
    log = _sideswipe()
    T = log.num_steps
    occ = straddling(T)  # ego between lanes: the lateral collision is its fault
    col = no_at_fault_collisions(log, occupancy=occ)
    assert [(c.type, c.at_fault) for c in col.collisions] == [("active-lateral", True)]
    k = col.collisions[0].frame
    old, _ = time_to_collision(log, occupancy=occ, collisions=NO_COLLISIONS)
    assert np.all(old == np.inf)  # no projected overlap ever: the old metric passed this run
    assert ttc_within_bound(log, occupancy=occ, collisions=NO_COLLISIONS).value == 1.0
    ttc, who = time_to_collision(log, occupancy=occ)
    assert ttc[k] == 0.0 and who[k] == 1
    assert np.all(np.delete(ttc, k) == np.inf)  # only the collision frame; the track is out of TTC after
    res = ttc_within_bound(log, occupancy=occ)
    assert res.value == 0.0 and res.first_fail_frame == k and res.min_ttc == 0.0
    assert res.min_ttc_frame == k and res.min_ttc_track_id == "veh0"
    # the same sideswipe with the ego inside its lane is not at fault: TTC keeps the projection
    res = ttc_within_bound(log, occupancy=in_lane(T))
    assert res.value == 1.0 and res.min_ttc == np.inf


def test_stopped_track_collision_sets_ttc_zero_and_fails_the_bound():
    """The ego crabs sideways into a parked truck while passing it: always at fault (stopped track), and
    never a projected overlap before (the projection runs along the ego's heading, parallel to the truck)."""
    T = 40
    t = np.arange(T) * DT
    ego = track(T, 0.0, 0.0, speed=10.0)
    ego["y"] = np.where(t < 2.0, 0.0, 2.0 * (t - 2.0))  # drifts left at 2 m/s from t = 2 s (x = 20 m)
    truck = track(T, 25.0, 3.2, speed=0.0, length=12.0, width=2.0)  # lateral gap 1.05 m
    log = make_log(ego, truck)
    occ = in_lane(T)  # even inside its lane: hitting a stopped track is at fault
    col = no_at_fault_collisions(log, occupancy=occ)
    assert [(c.type, c.at_fault) for c in col.collisions] == [("stopped-track", True)]
    k = col.collisions[0].frame
    assert 2.0 < log.t[k] < 3.0
    old = ttc_within_bound(log, occupancy=occ, collisions=NO_COLLISIONS)
    assert old.value == 1.0 and old.min_ttc == np.inf  # the old verdict: within bound
    res = ttc_within_bound(log, occupancy=occ, collisions=col)
    assert res.value == 0.0 and res.ttc[k] == 0.0 and res.first_fail_frame == k
    assert ttc_within_bound(log, occupancy=occ).value == 0.0  # collisions computed inside: same


def test_collision_free_runs_keep_their_ttc():
    T = 5
    lead_x = 0.5 * EGO.length + 7.95 + 2.5  # closing on a stopped car at 10 m/s, 7.95 m bumper to bumper
    close = make_log(track(T, 0, 0, speed=10.0), track(T, lead_x, 0, speed=0.0))
    res = ttc_within_bound(close, occupancy=in_lane(T))
    assert res.value == 0.0 and res.ttc == pytest.approx([0.8, 0.7, 0.6, 0.5, 0.4])
    far = make_log(track(T, 0, 0, speed=10.0), track(T, 0.5 * EGO.length + 20.0 + 2.5, 0, speed=10.0))
    assert ttc_within_bound(far, occupancy=in_lane(T)).value == 1.0
    # a collision that is not the ego's fault (rear-ended) changes nothing either
    rear = make_log(track(80, 20.0, 0, speed=5.0), track(80, 0.0, 0, speed=12.0))
    col = no_at_fault_collisions(rear, occupancy=in_lane(80))
    assert [c.type for c in col.collisions] == ["active-rear"] and not col.at_fault
    new, _ = time_to_collision(rear, occupancy=in_lane(80))
    old, _ = time_to_collision(rear, occupancy=in_lane(80), collisions=NO_COLLISIONS)
    assert np.array_equal(new, old) and ttc_within_bound(rear, occupancy=in_lane(80)).value == 1.0


def test_projection_stops_before_the_horizon_end():
    tau = projection_times()
    assert len(tau) == 29 and tau[0] == pytest.approx(0.1) and tau[-1] == pytest.approx(2.9)

    def ttc_at(gap):  # closing at 10 m/s on a stopped car `gap` m ahead, bumper to bumper
        log = make_log(track(1, 0, 0, speed=10.0), track(1, 0.5 * EGO.length + gap + 2.5, 0, speed=0.0))
        return time_to_collision(log, occupancy=in_lane(1))[0][0]

    assert ttc_at(28.95) == pytest.approx(2.9)  # the last step tested
    assert ttc_at(29.95) == np.inf  # would overlap at 3.0 s: not tested (it was 3.0 before)
    assert time_to_collision(make_log(track(1, 0, 0, speed=10.0), track(1, 0.5 * EGO.length + 29.95 + 2.5, 0,
                                                                          speed=0.0)),
                             occupancy=in_lane(1), horizon=3.05)[0][0] == pytest.approx(3.0)


# ---------------------------------------------------------------- comfort
V, W, T_LC, T0 = 15.0, 3.5, 3.0, 2.0  # a 3.5 m lane change over 3 s at 15 m/s, starting at t = 2 s


def _lane_change(t):
    """A septic lateral profile (lateral speed, acceleration and jerk 0 at both ends) and its derivatives."""
    s = np.clip((t - T0) / T_LC, 0.0, 1.0)
    y = W * (35 * s**4 - 84 * s**5 + 70 * s**6 - 20 * s**7)
    y1 = W / T_LC * (140 * s**3 - 420 * s**4 + 420 * s**5 - 140 * s**6)
    y2 = W / T_LC**2 * (420 * s**2 - 1680 * s**3 + 2100 * s**4 - 840 * s**5)
    y3 = W / T_LC**3 * (840 * s - 5040 * s**2 + 8400 * s**3 - 4200 * s**4)
    return y, y1, y2, y3


def _analytic_peaks():
    """|yaw rate| and |yaw acceleration| peaks of heading = atan2(y', V), on a fine grid."""
    _, y1, y2, y3 = _lane_change(np.linspace(T0, T0 + T_LC, 30001))
    q = V * V + y1 * y1
    rate = V * y2 / q
    accel = V * (y3 * q - 2.0 * y1 * y2 * y2) / q**2
    return np.abs(rate).max(), np.abs(accel).max()


def _lane_change_log(T=70):
    t = np.arange(T) * DT
    y, y1, _, _ = _lane_change(t)
    ego = {"x": V * t, "y": y, "heading": np.arctan2(y1, V), "speed": np.hypot(V, y1), "accel": np.zeros(T)}
    return make_log(ego)


def test_yaw_signals_are_savgol_at_the_devkit_windows():
    log = _lane_change_log()
    yaw = np.unwrap(log.heading[:, 0])
    sig = comfort_signals(log)
    np.testing.assert_allclose(sig["yaw_rate"], savgol_filter(yaw, 5, 2, deriv=1, delta=DT), rtol=0, atol=1e-8)
    np.testing.assert_allclose(sig["yaw_accel"], savgol_filter(yaw, 5, 3, deriv=2, delta=DT), rtol=0, atol=1e-8)
    np.testing.assert_allclose(sig["lat_accel"], log.speed[:, 0] * sig["yaw_rate"], rtol=0, atol=1e-7)


def test_lane_change_yaw_peaks_match_the_analytic_ones():
    rate_peak, accel_peak = _analytic_peaks()
    sig = comfort_signals(_lane_change_log())
    assert np.abs(sig["yaw_rate"]).max() == pytest.approx(rate_peak, rel=0.05)
    assert np.abs(sig["yaw_accel"]).max() == pytest.approx(accel_peak, rel=0.05)


def test_longitudinal_signals_smooth_the_logged_acceleration():
    T = 60
    rng = np.random.default_rng(0)
    a = 0.5 * np.sin(np.arange(T) * DT) + 0.05 * rng.standard_normal(T)
    log = make_log(track(T, speed=10.0, accel=a))
    sig = comfort_signals(log)
    first = np.r_[a[1], a[1:]]  # the first frame takes the second's (comfort.py: no measurement there)
    lon = savgol_filter(first, 8, 2)  # the devkit's even window, scipy's default mode
    np.testing.assert_allclose(sig["lon_accel"], lon, rtol=0, atol=1e-8)
    np.testing.assert_allclose(sig["lon_jerk"], savgol_filter(sig["lon_accel"], 15, 2, deriv=1, delta=DT),
                               rtol=0, atol=1e-8)
    # scipy's even window reports the fit at t + dt/2 inside (half a sample ahead), at t in the ends
    ramp = make_log(track(T, speed=10.0, accel=0.2 * np.arange(T) * DT))
    lon = comfort_signals(ramp)["lon_accel"]
    np.testing.assert_allclose(lon[4:-4], 0.2 * (np.arange(4, T - 4) + 0.5) * DT, atol=1e-8)
    np.testing.assert_allclose(lon[-4:], 0.2 * np.arange(T - 4, T) * DT, atol=1e-8)
    # the logged acceleration, not d(speed)/dt: a speed series that disagrees does not move it
    flat = make_log(track(T, speed=10.0))
    flat.speed[:, 0] += np.linspace(0.0, 3.0, T)  # 5 m/s^2 in the speeds, 0 logged
    assert comfort(flat).extremes["lon_accel"] == 0.0


def test_the_first_frames_placeholder_acceleration_is_no_jerk():
    """A controlled ego's log starts with acceleration 0 (the controller's initial value): braking at
    -3.5 m/s^2 from the first step must not read as a 4.4 m/s^3 start-up jerk."""
    T = 80
    a = np.full(T, -3.5)
    a[0] = 0.0
    res = comfort(make_log(track(T, speed=25.0, accel=a)))
    assert res.value == 1.0 and res.extremes["lon_accel"] == pytest.approx(-3.5) and res.extremes["lon_jerk"] == 0.0


@pytest.mark.parametrize("T", [1, 2, 3, 4, 6])
def test_short_logs_are_judged_without_errors(T):
    tr = track(T, speed=10.0, accel=1.0)
    tr["heading"] = 0.3 * np.arange(T) * DT
    res = comfort(make_log(tr))
    assert res.value == 1.0, res
    sig = comfort_signals(make_log(tr))
    assert all(len(s) == T and np.isfinite(s).all() for s in sig.values())
    assert sig["lon_accel"] == pytest.approx(np.ones(T))
    if T >= 2:
        assert sig["yaw_rate"] == pytest.approx(np.full(T, 0.3))  # a linear heading: exact for any fit
    assert sig["yaw_accel"] == pytest.approx(np.zeros(T), abs=1e-6)


# ---------------------------------------------------------------- driving direction
def test_driving_direction_sums_n_plus_one_steps():
    T = 50
    log = make_log(track(T))
    # 0.19 m back per frame: 1.9 m over 10 steps (compliant), 2.09 m over the devkit's 11 (0.5)
    res = driving_direction_compliance(log, progress=np.full(T, -0.19))
    assert res.value == 0.5 and res.worst_backward_m == pytest.approx(11 * 0.19)
    # 0.55 m per frame: 6.05 m over 11 steps -> 0 (5.5 m over 10 would give 0.5)
    assert driving_direction_compliance(log, progress=np.full(T, -0.55)).value == 0.0
    # the first frames sum what there is: 5 frames back at 0.5 m then forward at 1 m/frame; every full
    # window is net forward, the window cut at the log's start is 2.5 m back
    prog = np.where(np.arange(T) < 5, -0.5, 1.0)
    res = driving_direction_compliance(log, progress=prog)
    assert res.worst_backward_m == pytest.approx(2.5) and res.worst_window_end_frame == 4 and res.value == 0.5


# ---------------------------------------------------------------- speed limit
def test_speed_limit_is_a_plain_sum():
    T = 11  # 1 s
    speed = np.full(T, 20.0)
    speed[-1] = 20.0 + 2.23  # over by the full tolerance on the last frame only
    tr = track(T, speed=20.0)
    tr["speed"] = speed
    res = speed_limit_compliance(make_log(tr), limit=20.0)
    # sum(over) x dt / (2.23 x duration) = 2.23 x 0.1 / (2.23 x 1.0); a trapezoid would give half of that
    assert res.overspeed_integral == pytest.approx(2.23 * DT)
    assert res.value == pytest.approx(0.9)
    # constant over-speed of half the tolerance: T frames over a duration of T - 1 steps
    const = speed_limit_compliance(make_log(track(T, speed=21.115)), limit=20.0)
    assert const.value == pytest.approx(1.0 - 0.5 * T / (T - 1))
    # one frame: no duration, scored 1 as in the devkit
    assert speed_limit_compliance(make_log(track(1, speed=30.0)), limit=20.0).value == 1.0
