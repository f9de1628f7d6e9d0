"""nuPlan-style metrics on hand-made run logs with known answers."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

from scenarios.metrics import (
    EgoOccupancy,
    classify_collision,
    combine,
    comfort,
    drivable_area_compliance,
    driving_direction_compliance,
    ego_occupancy,
    ego_progress_along_expert,
    no_at_fault_collisions,
    score_run,
    speed_limit_compliance,
    time_to_collision,
    ttc_within_bound,
)
from sumo_bridge.runlog import ROLE_ADVERSARY, ROLE_BACKGROUND, ROLE_EGO, RunLog
from sumo_bridge.vehicle import VehicleParams

DT = 0.1
EGO = VehicleParams()
LANE_Y = (-8.75, -5.25, -1.75)  # highway-3lane lane centres (x east, lanes 3.5 m wide, road y in [-10.5, 0])


# ---------------------------------------------------------------- hand-made logs
def track(T, x0=0.0, y0=0.0, heading=0.0, speed=10.0, accel=None, **extra):
    """A straight-line agent: heading fixed, speed constant or from `accel` [T] (trapezoid-integrated)."""
    t = np.arange(T) * DT
    if accel is not None:
        accel = np.broadcast_to(np.asarray(accel, float), (T,))
        v = speed + np.concatenate([[0.0], np.cumsum(0.5 * (accel[1:] + accel[:-1]) * DT)])
    else:
        v = np.full(T, float(speed))
        accel = np.zeros(T)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * DT)])
    a = {"x": x0 + s * np.cos(heading), "y": y0 + s * np.sin(heading), "heading": np.full(T, float(heading)),
         "speed": v, "accel": np.asarray(accel, float), "t": t}
    a.update(extra)
    return a


def make_log(ego, *others, ego_params=EGO):
    """RunLog from agent dicts (x, y, heading, speed [T]; optional role, length, width, id)."""
    agents = [dict(ego, role=ROLE_EGO, length=ego_params.length, width=ego_params.width, id="ego")]
    for i, o in enumerate(others):
        agents.append({"role": ROLE_BACKGROUND, "length": 5.0, "width": 2.0, "id": f"veh{i}", **o})
    T = len(ego["x"])
    col = lambda k: np.stack([np.broadcast_to(np.asarray(a[k], float), (T,)) for a in agents], 1)  # noqa: E731
    return RunLog(
        dt=DT, t=np.arange(T) * DT, agent_ids=np.array([a["id"] for a in agents]),
        role=np.array([a["role"] for a in agents], np.int8),
        length=np.array([a["length"] for a in agents], float), width=np.array([a["width"] for a in agents], float),
        x=col("x"), y=col("y"), heading=col("heading"), speed=col("speed"),
        accel=col("accel") if all("accel" in a for a in agents) else np.zeros((T, len(agents))),
        ego_plan=np.full((T, 2, 3), np.nan), ego_steer=np.zeros(T), ego_params=ego_params,
    )


def in_lane(T):
    return EgoOccupancy.in_lane_everywhere(T)


def straddling(T):
    return EgoOccupancy(np.zeros(T, int), np.zeros(T, bool), np.zeros(T, bool))


# ---------------------------------------------------------------- the network
@pytest.fixture(scope="session")
def networks_cache(tmp_path_factory):
    """A private network cache for the session (set before anything is built, restored after)."""
    pytest.importorskip("networks.lanemap")
    old = os.environ.get("SUMO_BRIDGE_CACHE")
    os.environ["SUMO_BRIDGE_CACHE"] = str(tmp_path_factory.mktemp("cache"))
    yield
    if old is None:
        os.environ.pop("SUMO_BRIDGE_CACHE", None)
    else:
        os.environ["SUMO_BRIDGE_CACHE"] = old


def _lanemap(name):
    from networks import resolve_network
    from networks.lanemap import LaneMap

    return LaneMap.from_net(resolve_network(name))


@pytest.fixture(scope="session")
def lanemap(networks_cache):
    return _lanemap("highway-3lane")


@pytest.fixture(scope="session")
def curved_lanemap(networks_cache):
    return _lanemap("highway-curved")


@pytest.fixture(scope="session")
def urban_lanemap(networks_cache):
    return _lanemap("urban-grid")  # two-way streets; eastbound A0B0 lanes at y = 95.2, 98.4, westbound at 101.6, 104.8


# ---------------------------------------------------------------- collisions
def test_rear_ending_a_stopped_leader_is_at_fault():
    T = 60
    log = make_log(track(T, 0, 0, speed=10.0), track(T, 30.0, 0, speed=0.0))
    res = no_at_fault_collisions(log, occupancy=in_lane(T))
    assert [c.type for c in res.collisions] == ["stopped-track"]
    assert res.collisions[0].at_fault and res.value == 0.0
    # first overlap: ego front (centre + 2.588 - ...) reaches the leader's rear at x = 27.5
    front = log.x[:, 0] + 0.5 * EGO.length
    assert res.collisions[0].frame == int(np.flatnonzero(front >= 27.5)[0])


def test_rear_ending_a_slower_leader_is_active_front_at_fault():
    T = 80
    log = make_log(track(T, 0, 0, speed=12.0), track(T, 25.0, 0.3, speed=5.0, role=ROLE_ADVERSARY))
    res = no_at_fault_collisions(log, occupancy=in_lane(T))
    assert [(c.type, c.at_fault, c.role) for c in res.collisions] == [("active-front", True, "adversary")]
    assert res.value == 0.0


def test_being_rear_ended_is_not_at_fault():
    T = 80
    moving = make_log(track(T, 20.0, 0, speed=5.0), track(T, 0.0, 0, speed=12.0))
    res = no_at_fault_collisions(moving, occupancy=in_lane(T))
    assert [c.type for c in res.collisions] == ["active-rear"]
    assert res.value == 1.0
    stopped = make_log(track(T, 20.0, 0, speed=0.0), track(T, 0.0, 0, speed=12.0))
    res = no_at_fault_collisions(stopped, occupancy=in_lane(T))
    assert [c.type for c in res.collisions] == ["stopped-ego"] and res.value == 1.0


def _sideswipe(T=40):
    ego = track(T, 0, 0, speed=10.0)
    side = track(T, -1.0, 3.0, speed=10.0)
    side["y"] = 3.0 - 1.0 * np.arange(T) * DT  # drifts into the ego's left side at 1 m/s
    return ego, side


def test_lateral_sideswipe_fault_depends_on_the_ego_being_in_its_lane():
    ego, side = _sideswipe()
    log = make_log(ego, side)
    res = no_at_fault_collisions(log, occupancy=in_lane(log.num_steps))
    assert [(c.type, c.at_fault) for c in res.collisions] == [("active-lateral", False)]
    assert res.value == 1.0
    res = no_at_fault_collisions(log, occupancy=straddling(log.num_steps))
    assert [(c.type, c.at_fault) for c in res.collisions] == [("active-lateral", True)]
    assert res.value == 0.0


def test_each_track_counts_once_and_static_objects_cost_half():
    T = 60
    log = make_log(track(T, 0, 0, speed=10.0), track(T, 30.0, 0, speed=0.0), track(T, 30.0, 2.0, speed=0.0))
    res = no_at_fault_collisions(log, occupancy=in_lane(T), static=np.array([False, True, False]))
    assert len(res.collisions) == 2 and res.value == 0.0  # a vehicle at fault -> 0
    res = no_at_fault_collisions(log, occupancy=in_lane(T), static=np.array([False, True, True]))
    assert res.value == 0.0  # two static objects
    one = make_log(track(T, 0, 0, speed=10.0), track(T, 30.0, 0, speed=0.0))
    assert no_at_fault_collisions(one, occupancy=in_lane(T), static=np.array([False, True])).value == 0.5
    assert classify_collision(3.0, 3.0, False, np.deg2rad(151), False) == "active-rear"
    assert classify_collision(3.0, 3.0, False, np.deg2rad(149), False) == "active-lateral"


def test_absent_agents_never_collide():
    T = 30
    other = track(T, 0.0, 0.0, speed=10.0)
    other["x"] = np.where(np.arange(T) < 20, np.nan, other["x"])  # appears on top of the ego at frame 20
    log = make_log(track(T, 0, 0, speed=10.0), other)
    res = no_at_fault_collisions(log, occupancy=in_lane(T))
    assert [c.frame for c in res.collisions] == [20]


def test_sideswipe_on_the_real_map(lanemap):
    ego, side = _sideswipe()
    ego["x"] = ego["x"] + 100.0
    ego["y"] = ego["y"] + LANE_Y[1]
    side["x"] = side["x"] + 100.0
    side["y"] = side["y"] + LANE_Y[1]
    log = make_log(ego, side)
    occ = ego_occupancy(log, lanemap)
    assert occ.in_one_lane.all() and not occ.on_internal.any()
    assert no_at_fault_collisions(log, lanemap).value == 1.0
    # the ego straddling the boundary between the middle and left lanes -> at fault
    ego["y"] = ego["y"] + 1.75
    side["y"] = side["y"] + 1.75
    log = make_log(ego, side)
    assert not ego_occupancy(log, lanemap).in_one_lane.any()
    res = no_at_fault_collisions(log, lanemap)
    assert res.value == 0.0 and res.collisions[0].type == "active-lateral"


# ---------------------------------------------------------------- TTC
def test_ttc_below_bound_fails_and_safe_headway_passes():
    T = 5
    gap = 7.95  # bumper to bumper, closing at 10 m/s -> first projected overlap at 0.8 s
    lead_x = 0.5 * EGO.length + gap + 2.5
    close = make_log(track(T, 0, 0, speed=10.0), track(T, lead_x, 0, speed=0.0))
    res = ttc_within_bound(close, occupancy=in_lane(T))
    assert res.value == 0.0 and res.first_fail_frame == 0
    assert res.ttc == pytest.approx([0.8, 0.7, 0.6, 0.5, 0.4])  # the gap closes 1 m per frame
    assert res.min_ttc == pytest.approx(0.4) and res.min_ttc_frame == 4
    assert res.min_ttc_track_id == "veh0"
    safe = make_log(track(T, 0, 0, speed=10.0), track(T, 0.5 * EGO.length + 20.0 + 2.5, 0, speed=10.0))
    res = ttc_within_bound(safe, occupancy=in_lane(T))
    assert res.value == 1.0 and res.min_ttc == np.inf and json.dumps(res.to_dict())
    # 1.5 s headway to a stopped car: within the horizon but above the bound
    far = make_log(track(1, 0, 0, speed=10.0), track(1, 0.5 * EGO.length + 14.95 + 2.5, 0, speed=0.0))
    res = ttc_within_bound(far, occupancy=in_lane(1))
    assert res.value == 1.0 and res.min_ttc == pytest.approx(1.5)


def test_ttc_ignores_stopped_ego_and_tracks_behind_and_side_tracks_unless_straddling():
    T = 3
    lead_x = 0.5 * EGO.length + 5.0 + 2.5
    stopped = make_log(track(T, 0, 0, speed=0.0), track(T, lead_x, 0, speed=-5.0))  # oncoming in reverse
    assert ttc_within_bound(stopped, occupancy=in_lane(T)).min_ttc == np.inf
    behind = make_log(track(T, 0, 0, speed=5.0), track(T, -10.0, 0, speed=15.0))
    assert ttc_within_bound(behind, occupancy=in_lane(T)).value == 1.0
    # a car to the front-left (bearing ~ 60 deg) converging: counts only when the ego straddles lanes
    side = track(T, 3.0, 3.5, heading=-0.6, speed=6.0)
    log = make_log(track(T, 0, 0, speed=10.0), side)
    assert time_to_collision(log, occupancy=in_lane(T))[0][0] == np.inf
    ttc, who = time_to_collision(log, occupancy=straddling(T))
    assert ttc[0] <= 0.95 and who[0] == 1


# ---------------------------------------------------------------- comfort
def test_five_mps3_longitudinal_jerk_fails_comfort_and_smooth_run_passes():
    T = 150
    t = np.arange(T) * DT
    # acceleration ramps from -3.9 to +2.3 m/s^2 at 5 m/s^3 (within the acceleration bounds)
    jerky = make_log(track(T, speed=20.0, accel=np.clip(-3.9 + 5.0 * (t - 5.0), -3.9, 2.3)))
    res = comfort(jerky)
    assert res.value == 0.0 and res.failed == ["lon_jerk"]
    smooth = make_log(track(T, speed=20.0, accel=np.clip(-3.0 + 2.0 * (t - 5.0), -3.0, 2.0)))
    res = comfort(smooth)
    assert res.value == 1.0, res.extremes
    assert json.dumps(res.to_dict())


def test_comfort_has_no_end_spikes_and_catches_hard_braking_and_turning():
    T = 100
    near_bound = make_log(track(T, speed=5.0, accel=2.3))  # constant 2.3 m/s^2 from the first to the last frame
    res = comfort(near_bound)
    assert res.value == 1.0 and res.extremes["lon_accel"] == pytest.approx(2.3, abs=1e-6)
    assert abs(res.extremes["lon_jerk"]) < 1e-6
    braking = make_log(track(T, speed=30.0, accel=-5.0))
    assert "lon_accel" in comfort(braking).failed
    turning = track(T, speed=10.0)
    turning["heading"] = 1.2 * np.arange(T) * DT  # 1.2 rad/s yaw rate, wraps past pi
    res = comfort(make_log(turning))
    assert set(res.failed) == {"yaw_rate", "lat_accel"} and res.extremes["yaw_rate"] == pytest.approx(1.2)


def test_comfort_ignores_single_frame_glitches_at_the_ends():
    """A 0.5 m/s speed step on the first and last frames (e.g. SUMO's insertion speed) is not a jerk: a
    polynomial evaluated at the window's edge would report ~5 m/s^3 there."""
    tr = track(150, speed=15.0)
    tr["speed"][0] -= 0.5
    tr["speed"][-1] += 0.5
    res = comfort(make_log(tr))
    assert res.value == 1.0 and abs(res.extremes["lon_jerk"]) < 1.0, res.extremes


# ---------------------------------------------------------------- speed limit
def test_speed_limit_override_scales_with_overspeed():
    T = 50
    assert speed_limit_compliance(make_log(track(T, speed=20.0 + 2.23)), limit=20.0).value == pytest.approx(0.0, abs=1e-9)
    # the devkit's plain sum: T frames of over-speed x dt over a duration of (T - 1) dt
    half = speed_limit_compliance(make_log(track(T, speed=20.0 + 1.115)), limit=20.0).value
    assert half == pytest.approx(1.0 - 0.5 * T / (T - 1))
    ok = speed_limit_compliance(make_log(track(T, speed=19.0)), limit=20.0)
    assert ok.value == 1.0 and ok.first_violation_frame is None


def test_speed_limit_from_the_map(lanemap):
    T = 80
    limit = 30.0  # highway-3lane
    over = make_log(track(T, 100.0, LANE_Y[0], speed=limit + 2.23))
    res = speed_limit_compliance(over, lanemap)
    assert res.value == pytest.approx(0.0, abs=1e-9) and res.max_overspeed == pytest.approx(2.23)
    # crossing the junction at x = 833.33 (internal lane): its limit is its neighbours'
    fine = make_log(track(T, 820.0, LANE_Y[0], speed=limit - 1.0))
    assert speed_limit_compliance(fine, lanemap).value == 1.0


# ---------------------------------------------------------------- drivable area
def test_leaving_the_road_fails_drivable_area(lanemap):
    T = 60
    # drives at 30 deg to the right out of the right lane (road edge at y = -10.5)
    off = make_log(track(T, 100.0, LANE_Y[0], heading=-0.5, speed=5.0))
    res = drivable_area_compliance(off, lanemap)
    assert res.value == 0.0 and res.max_outside_m > 0.3
    # the failing frame is the first with a corner more than 0.3 m beyond y = -10.5
    from sumo_bridge.geometry import box_corners

    c = box_corners(off.x[:, 0], off.y[:, 0], off.heading[:, 0], EGO.length, EGO.width)
    assert res.first_fail_frame == int(np.flatnonzero(c[..., 1].min(-1) < -10.8)[0])
    # on the edge lines but within 0.3 m: passes
    edge = make_log(track(T, 100.0, -10.5 + 0.5 * EGO.width - 0.25, speed=10.0))
    res = drivable_area_compliance(edge, lanemap)
    assert res.value == 1.0 and 0.2 < res.max_outside_m < 0.3


# ---------------------------------------------------------------- driving direction
def test_driving_direction_from_progress():
    T = 50
    log = make_log(track(T))
    back = np.full(T, -0.8)  # 8 m/s backwards: 8.8 m per window of 11 steps
    assert driving_direction_compliance(log, progress=back).value == 0.0
    assert driving_direction_compliance(log, progress=np.full(T, -0.3)).value == 0.5
    assert driving_direction_compliance(log, progress=np.full(T, 0.5)).value == 1.0


def test_driving_backwards_6m_fails_direction(lanemap):
    T = 40
    back = make_log(track(T, 200.0, LANE_Y[1], heading=0.0, speed=-7.0))  # reversing 7 m/s
    res = driving_direction_compliance(back, lanemap)
    assert res.value == 0.0 and res.worst_backward_m == pytest.approx(7.7, rel=1e-6)  # 11 steps of 0.7 m
    slow = make_log(track(T, 200.0, LANE_Y[1], heading=0.0, speed=-3.0))
    assert driving_direction_compliance(slow, lanemap).value == 0.5
    # turned around, driving west in an eastbound lane
    wrong_way = make_log(track(T, 200.0, LANE_Y[1], heading=np.pi, speed=10.0))
    assert driving_direction_compliance(wrong_way, lanemap).value == 0.0
    forward = make_log(track(T, 820.0, LANE_Y[1], speed=20.0))  # across the junction
    assert driving_direction_compliance(forward, lanemap).value == 1.0


def test_driving_against_the_lane_on_a_two_way_street_fails(urban_lanemap):
    T = 40
    # heading east in the westbound lane B0A0_1 (the eastbound lanes lie 3.2 m to the right)
    wrong = make_log(track(T, 130.0, 101.6, heading=0.0, speed=10.0))
    res = driving_direction_compliance(wrong, urban_lanemap)
    assert res.value == 0.0 and res.worst_backward_m == pytest.approx(11.0, rel=1e-3)  # 11 steps of 1 m
    right = make_log(track(T, 130.0, 98.4, heading=0.0, speed=10.0))
    assert driving_direction_compliance(right, urban_lanemap).value == 1.0
    # straight across the junction at B0 (overlapping internal lanes): still compliant
    across = make_log(track(60, 250.0, 98.4, heading=0.0, speed=10.0))
    res = driving_direction_compliance(across, urban_lanemap)
    assert res.value == 1.0 and res.worst_backward_m < 0.5


# ---------------------------------------------------------------- progress
def test_progress_ratio_against_the_expert_path():
    expert = np.stack([np.linspace(0, 100, 151), np.zeros(151)], -1)
    half = np.stack([np.linspace(0, 50, 151), np.full(151, 1.5)], -1)  # offset laterally: still 50 m along
    res = ego_progress_along_expert(half, expert)
    assert res.value == pytest.approx(0.5) and res.making_progress == 1.0 and res.ego_progress_m == pytest.approx(50.0)
    slow = ego_progress_along_expert(np.stack([np.linspace(0, 10, 50), np.zeros(50)], -1), expert)
    assert slow.value == pytest.approx(0.1) and slow.making_progress == 0.0
    assert ego_progress_along_expert(np.stack([np.linspace(0, -5, 50), np.zeros(50)], -1), expert).value == 0.0
    assert ego_progress_along_expert(np.stack([np.linspace(0, 130, 50), np.zeros(50)], -1), expert).value == 1.0
    # tiny expert and tiny ego: both floored at 2 m
    assert ego_progress_along_expert(np.zeros((5, 2)), np.zeros((5, 2))).value == 1.0
    # an L-shaped expert path: arc length, not straight-line distance
    L = np.array([[0, 0], [50, 0], [50, 50]], float)
    assert ego_progress_along_expert(np.array([[0, 0], [50.0, 25.0]]), L).ego_progress_m == pytest.approx(75.0)


# ---------------------------------------------------------------- the score
def test_combine_is_the_weighted_formula():
    m = {"no_at_fault_collisions": 1.0, "drivable_area": 1.0, "making_progress": 1.0, "driving_direction": 0.5}
    w = {"progress": 0.6, "ttc": 1.0, "speed_limit": 0.25, "comfort": 0.0}
    assert combine(m, w) == pytest.approx(0.5 * (5 * 0.6 + 5 * 1.0 + 4 * 0.25 + 2 * 0.0) / 16)


def test_clean_run_scores_the_weighted_formula(lanemap):
    T = 150
    ego = track(T, 100.0, LANE_Y[1], speed=30.0 + 1.115)  # over the limit by half the tolerance: speed 0.5
    lead = track(T, 100.0 + 60.0, LANE_Y[1], speed=31.115)  # a safe, constant headway
    side = track(T, 100.0, LANE_Y[0], speed=31.115)  # alongside, in the next lane
    log = make_log(ego, lead, side)
    ego_m = log.x[-1, 0] - log.x[0, 0]
    expert = np.stack([100.0 + np.linspace(0, ego_m / 0.6, 100), np.full(100, LANE_Y[1])], -1)  # progress 0.6
    out = score_run(log, lanemap, expert)
    json.dumps(out, allow_nan=False)
    assert out["multipliers"] == {"no_at_fault_collisions": 1.0, "drivable_area": 1.0, "making_progress": 1.0,
                                  "driving_direction": 1.0}
    assert out["weighted"]["progress"] == pytest.approx(0.6)
    speed = 1.0 - 0.5 * T / (T - 1)  # half the tolerance over T frames, plain sum x dt / ((T - 1) dt)
    assert out["weighted"]["speed_limit"] == pytest.approx(speed)
    assert out["weighted"]["ttc"] == 1.0 and out["weighted"]["comfort"] == 1.0
    assert out["score"] == pytest.approx((5 * 0.6 + 5 * 1.0 + 4 * speed + 2 * 1.0) / 16)
    assert out["at_fault_collisions"] == [] and out["min_ttc"] is None
    assert out["ego_progress_m"] == pytest.approx(ego_m)


def test_score_run_reports_at_fault_collisions(lanemap):
    T = 60
    log = make_log(track(T, 100.0, LANE_Y[1], speed=10.0), track(T, 130.0, LANE_Y[1], speed=0.0))
    expert = np.stack([np.linspace(100, 160, 50), np.full(50, LANE_Y[1])], -1)
    out = score_run(log, lanemap, expert)
    assert out["score"] == 0.0 and out["multipliers"]["no_at_fault_collisions"] == 0.0
    assert [(c["track_id"], c["type"]) for c in out["at_fault_collisions"]] == [("veh0", "stopped-track")]
    assert out["metrics"]["ttc"]["value"] == 0.0 and out["min_ttc"] <= 0.95
    json.dumps(out, allow_nan=False)


def test_lane_following_on_a_curve_is_clean(curved_lanemap):
    from networks import main_route

    lm = curved_lanemap
    lanes = lm.route_path(int(lm.lanes_of(main_route(lm)[0])[1]), 3000.0)
    T, v = 400, 25.0
    s = 100.0 + np.arange(T) * DT * v
    start = np.concatenate([[0.0], np.cumsum(lm.length[lanes])])
    k = np.searchsorted(start, s, side="right") - 1
    xy, h = lm.to_xy(np.asarray(lanes)[k], s - start[k], np.zeros(T))
    assert np.ptp(np.unwrap(h)) > 0.05  # the road really bends
    log = make_log({"x": xy[:, 0], "y": xy[:, 1], "heading": h, "speed": np.full(T, v)})
    out = score_run(log, lm, xy)
    assert out["score"] == pytest.approx(1.0), out
    assert out["ego_straddling_frames"] == 0
    # the same drive drifting 1.5 m off the lane centre straddles the lane boundary on every frame
    xy2, h2 = lm.to_xy(np.asarray(lanes)[k], s - start[k], np.full(T, 1.5))
    occ = ego_occupancy(make_log({"x": xy2[:, 0], "y": xy2[:, 1], "heading": h2, "speed": np.full(T, v)}), lm)
    assert occ.straddling.all()
