"""Adversary selection on real generated networks, with hand-placed vehicles of known answers."""
from __future__ import annotations

import json

import numpy as np
import pytest

from networks import LaneMap, UserError, main_route, resolve_network, route_lanes
from scenarios.stress.selection import RULES, select_adversary
from sumo_bridge.session import GHOST_PREFIX
from sumo_bridge.states import VehicleStates
from sumo_bridge.vehicle import VehicleParams

EGO_LEN = VehicleParams().length


@pytest.fixture(scope="session")
def net(private_cache):
    """name -> (LaneMap, route lanes of the main route)."""
    cache: dict[str, tuple[LaneMap, np.ndarray]] = {}

    def get(name: str):
        if name not in cache:
            lm = LaneMap.from_net(resolve_network(name))
            cache[name] = (lm, route_lanes(lm, main_route(lm)))
        return cache[name]
    return get


def snapshot(lm: LaneMap, *vehicles) -> VehicleStates:
    """Vehicles as (id, lane id, s, speed[, d]) on lane centrelines (the ego has the nuPlan size, others 5 x 2 m)."""
    ids = [v[0] for v in vehicles]
    lanes = np.array([lm.index[v[1]] for v in vehicles])
    s = np.array([v[2] for v in vehicles], float)
    d = np.array([v[4] if len(v) > 4 else 0.0 for v in vehicles], float)
    xy, heading = lm.to_xy(lanes, s, d)
    n = len(ids)
    length = np.array([EGO_LEN if i == "ego" else 5.0 for i in ids])
    return VehicleStates(ids, xy[:, 0], xy[:, 1], heading, np.array([v[3] for v in vehicles], float), np.zeros(n),
                         length, np.full(n, 2.0))


def pick(net, name, rule, *vehicles, **kw):
    lm, rl = net(name)
    return select_adversary(rule, snapshot(lm, *vehicles), "ego", lm, rl, **kw)


# ---------------------------------------------------------------- cut-in / combined
@pytest.mark.parametrize("rule", ["cut_in", "combined"])
def test_cut_in_picks_the_longitudinally_closest_neighbour(net, rule):
    sel = pick(net, "highway-3lane", rule, ("ego", "main.0_1", 400, 25), ("left", "main.0_2", 425, 25),
               ("right", "main.0_0", 390, 25), ("same", "main.0_1", 420, 25))
    assert sel.rule == rule and sel.vehicle == "right"
    assert sel.details["side"] == -1 and sel.details["longitudinal"] == pytest.approx(-10.0, abs=1e-6)
    assert {c["id"] for c in sel.details["candidates"]} == {"left", "right"}
    json.dumps(sel.to_dict())


def test_cut_in_tie_goes_to_the_vehicle_ahead(net):
    sel = pick(net, "highway-3lane", "cut_in", ("ego", "main.0_1", 400, 25), ("behind", "main.0_2", 390, 25),
               ("ahead", "main.0_0", 410, 25))
    assert sel.vehicle == "ahead" and sel.details["side"] == -1


def test_cut_in_window_edges(net):
    inside = pick(net, "highway-3lane", "cut_in", ("ego", "main.0_1", 400, 25), ("front", "main.0_2", 439.9, 25),
                  ("back", "main.0_0", 385.1, 25))
    assert {c["id"] for c in inside.details["candidates"]} == {"front", "back"}
    outside = pick(net, "highway-3lane", "cut_in", ("ego", "main.0_1", 400, 25), ("front", "main.0_2", 440.1, 25),
                   ("back", "main.0_0", 384.9, 25))
    assert outside.vehicle is None and outside.reason == "no vehicle in an adjacent lane within -15..+40 m"
    narrow = pick(net, "highway-3lane", "cut_in", ("ego", "main.0_1", 400, 25), ("front", "main.0_2", 430, 25),
                  ahead=20.0, behind=5.0)
    assert narrow.vehicle is None and "-5..+20 m" in narrow.reason


def test_cut_in_room_skips_a_candidate_just_behind_a_car_in_the_ego_lane(net):
    cars = (("ego", "main.0_1", 400, 25), ("squeezed", "main.0_2", 410, 25), ("lead", "main.0_1", 418, 25),
            ("free", "main.0_0", 385, 25))
    assert pick(net, "highway-3lane", "cut_in", *cars).vehicle == "squeezed"  # no room asked: the closest
    sel = pick(net, "highway-3lane", "cut_in", *cars, room=5.0)
    assert sel.vehicle == "free"  # 'squeezed' has 8 - 5 = 3 m to 'lead'; 'free' 28 m (the ego, its target, not counted)
    rooms = {c["id"]: c.get("room") for c in sel.details["candidates"]}
    assert rooms["squeezed"] == pytest.approx(3.0, abs=1e-6) and rooms["free"] == pytest.approx(28.0, abs=1e-6)
    none = pick(net, "highway-3lane", "cut_in", *cars, room=30.0)
    assert none.vehicle is None and "30 m of room" in none.reason
    with pytest.raises(UserError, match="room"):
        pick(net, "highway-3lane", "cut_in", *cars, room=-1.0)


def test_cut_in_ignores_vehicles_two_lanes_away_and_ghosts(net):
    sel = pick(net, "highway-3lane", "cut_in", ("ego", "main.0_0", 400, 25), ("far", "main.0_2", 405, 25),
               (GHOST_PREFIX + "ego", "main.0_1", 401, 25))
    assert sel.vehicle is None and "adjacent lane" in sel.reason
    assert sel.details["considered"] == 1


def test_cut_in_across_an_edge_boundary(net):
    sel = pick(net, "highway-3lane", "cut_in", ("ego", "main.0_1", 820, 25), ("next", "main.1_2", 10, 25))
    assert sel.vehicle == "next" and sel.details["side"] == 1
    assert sel.details["longitudinal"] == pytest.approx(833.33 - 820 + 10, abs=0.05)


def test_cut_in_on_the_curved_highway_is_measured_along_the_ego_lane(net):
    lm, rl = net("highway-curved")
    ego = lm.index["main.0_1"]
    # place the neighbours by the ego lane's own arc length, offset one lane width sideways
    pts, heading = lm.to_xy(np.array([ego, ego, ego]), np.array([400.0, 438.0, 442.0]), np.array([0.0, 3.5, -3.5]))
    states = VehicleStates(["ego", "inside", "beyond"], pts[:, 0], pts[:, 1], heading, np.full(3, 25.0), np.zeros(3),
                           np.array([EGO_LEN, 5.0, 5.0]), np.full(3, 2.0))
    sel = select_adversary("cut_in", states, "ego", lm, rl)
    assert sel.vehicle == "inside" and sel.details["side"] == 1
    assert sel.details["longitudinal"] == pytest.approx(38.0, abs=0.3)
    assert [c["id"] for c in sel.details["candidates"]] == ["inside"]  # "beyond" is 42 m along the ego lane
    # and across the curved edge boundary (main.0 -> main.1 through a junction lane)
    sel = pick(net, "highway-curved", "cut_in", ("ego", "main.0_1", lm.length[ego] - 10, 25), ("next", "main.1_0", 15, 25))
    assert sel.vehicle == "next" and sel.details["side"] == -1
    assert sel.details["longitudinal"] == pytest.approx(25.0, abs=1.0)


# ---------------------------------------------------------------- lead brake
def test_lead_brake_picks_the_leader_within_the_gap_window(net):
    sel = pick(net, "highway-3lane", "lead_brake", ("ego", "main.0_1", 400, 25), ("lead", "main.0_1", 430, 20),
               ("lead2", "main.0_1", 450, 20), ("side", "main.0_2", 415, 20), ("follower", "main.0_1", 380, 20))
    assert sel.vehicle == "lead"
    assert sel.details["gap"] == pytest.approx(30 - 0.5 * (EGO_LEN + 5.0), abs=1e-6)


def test_lead_brake_window_and_no_skipping_past_the_leader(net):
    far = pick(net, "highway-3lane", "lead_brake", ("ego", "main.0_1", 400, 25), ("lead", "main.0_1", 480, 20))
    assert far.vehicle is None and "outside 8..60 m" in far.reason and far.details["leader"] == "lead"
    close = pick(net, "highway-3lane", "lead_brake", ("ego", "main.0_1", 400, 25), ("lead", "main.0_1", 410, 20),
                 ("next", "main.0_1", 440, 20))
    assert close.vehicle is None and close.details["gap"] < 8.0
    half = 0.5 * (EGO_LEN + 5.0)  # centre offset = bumper gap + half
    for gap, chosen in ((59.9, True), (60.1, False), (8.1, True), (7.9, False)):
        sel = pick(net, "highway-3lane", "lead_brake", ("ego", "main.0_1", 400, 25), ("lead", "main.0_1", 400 + gap + half, 20))
        assert (sel.vehicle == "lead") is chosen, gap
    none = pick(net, "highway-3lane", "lead_brake", ("ego", "main.0_1", 400, 25), ("side", "main.0_0", 430, 20),
                (GHOST_PREFIX + "lead", "main.0_1", 430, 20))
    assert none.vehicle is None and none.reason.startswith("no leader on the ego's lane path")


def test_lead_brake_across_an_edge_boundary_on_the_curve(net):
    lm, _ = net("highway-curved")
    end = lm.length[lm.index["main.0_1"]]
    sel = pick(net, "highway-curved", "lead_brake", ("ego", "main.0_1", end - 15, 25), ("lead", "main.1_1", 20, 20))
    assert sel.vehicle == "lead"
    assert sel.details["gap"] == pytest.approx(35 - 0.5 * (EGO_LEN + 5.0), abs=1.0)


# ---------------------------------------------------------------- intersection
def test_intersection_picks_the_closest_arrival_times(net):
    # ego northbound on A0A1 towards junction A1; x and y westbound on B1A1, both going straight through A1
    sel = pick(net, "urban-grid", "intersection", ("ego", "A0A1_0", 120, 10), ("x", "B1A1_0", 110, 10),
               ("y", "B1A1_1", 100, 10), ("away", "A1B1_0", 20, 10), ("parallel", "A0A1_1", 130, 10))
    assert sel.vehicle == "x"
    ids = [c["id"] for c in sel.details["candidates"]]
    assert ids == ["x"]  # y has x ahead of it on the lane beside: not the first of its stream
    assert sel.details["dt"] < 0.2 and sel.details["t_ego"] <= 8.0 and sel.details["t_adversary"] <= 8.0
    assert sel.details["crossing"] == pytest.approx([104.8, 284.8], abs=0.5)


def test_intersection_needs_both_arrivals_within_the_horizon(net):
    # the crossing vehicle too slow to reach the crossing in 8 s
    slow = pick(net, "urban-grid", "intersection", ("ego", "A0A1_0", 120, 10), ("x", "B1A1_0", 20, 5))
    assert slow.vehicle is None and "within 8 s" in slow.reason
    # the ego too far from the junction
    far = pick(net, "urban-grid", "intersection", ("ego", "A0A1_0", 10, 10), ("x", "B1A1_0", 110, 10))
    assert far.vehicle is None
    stopped = pick(net, "urban-grid", "intersection", ("ego", "A0A1_0", 150, 0.0), ("x", "B1A1_0", 140, 10))
    assert stopped.vehicle is None and "stopped" in stopped.reason
    longer = pick(net, "urban-grid", "intersection", ("ego", "A0A1_0", 10, 10), ("x", "B1A1_0", 20, 5), horizon=30.0)
    assert longer.vehicle == "x"


def test_intersection_takes_only_the_first_vehicle_of_a_stream(net):
    # x is the better-timed crossing car, but lead is on its lane 12 m ahead of it: timed to the crossing,
    # x would run into lead's back; lead itself qualifies
    sel = pick(net, "urban-grid", "intersection", ("ego", "A0A1_0", 120, 10), ("x", "B1A1_0", 110, 10),
               ("lead", "B1A1_0", 122, 6))
    assert sel.vehicle == "lead" and [c["id"] for c in sel.details["candidates"]] == ["lead"]
    alone = pick(net, "urban-grid", "intersection", ("ego", "A0A1_0", 120, 10), ("x", "B1A1_0", 110, 10))
    assert alone.vehicle == "x"


def test_intersection_skips_a_candidate_that_would_meet_the_egos_oncoming_traffic_first(net):
    # x eastbound on left1A1 crosses the southbound lanes of A1 before the ego's northbound ones: timed to the ego,
    # it would pass them just as an oncoming car (southbound on A2A1, 20-30 m before the junction) does
    alone = pick(net, "urban-grid", "intersection", ("ego", "A0A1_0", 120, 10), ("x", "left1A1_0", 55, 10))
    assert alone.vehicle == "x"
    for s in (130, 135, 140):
        sel = pick(net, "urban-grid", "intersection", ("ego", "A0A1_0", 120, 10), ("x", "left1A1_0", 55, 10),
                   ("oncoming", "A2A1_0", s, 10))
        assert sel.vehicle is None and "other cross traffic" in sel.reason, s
    later = pick(net, "urban-grid", "intersection", ("ego", "A0A1_0", 120, 10), ("x", "left1A1_0", 55, 10),
                 ("oncoming", "A2A1_0", 40, 10))  # 12 s from the junction: long after x has passed
    assert later.vehicle == "x"
    # from the east x crosses the ego's lanes first: the oncoming car is no obstacle on its way there
    east = pick(net, "urban-grid", "intersection", ("ego", "A0A1_0", 120, 10), ("x", "B1A1_0", 110, 10),
                ("oncoming", "A2A1_0", 135, 10))
    assert east.vehicle == "x"


def test_intersection_skips_a_crossing_the_egos_leader_passes_just_before_it(net):
    # x from the east, timed to the ego, would have to slip in between the ego and the car it follows
    ego, x = ("ego", "A0A1_0", 120, 10), ("x", "B1A1_0", 110, 10)
    sel = pick(net, "urban-grid", "intersection", ego, x, ("lead", "A0A1_0", 140, 10))  # 2 s ahead at the crossing
    assert sel.vehicle is None and "follows another car" in sel.reason
    assert pick(net, "urban-grid", "intersection", ego, x, ("lead", "A0A1_0", 150, 10)).vehicle == "x"  # 3 s
    # a car queued at the light crawls: at constant speeds it would cross after the ego, which is no prediction
    assert pick(net, "urban-grid", "intersection", ego, x, ("queued", "A0A1_0", 160, 0.5)).vehicle == "x"


def test_intersection_excludes_vehicles_past_the_crossing_or_moving_away(net):
    sel = pick(net, "urban-grid", "intersection", ("ego", "A0A1_0", 120, 10), ("away", "A1B1_0", 5, 10),
               ("past", "A1left1_0", 5, 10), ("follower", "A0A1_0", 90, 12),
               (GHOST_PREFIX + "x", "B1A1_0", 110, 10))
    assert sel.vehicle is None


# ---------------------------------------------------------------- bad input
def test_bad_input_raises_user_error(net):
    lm, rl = net("highway-3lane")
    states = snapshot(lm, ("ego", "main.0_1", 400, 25))
    with pytest.raises(UserError, match="unknown adversary rule"):
        select_adversary("swerve", states, "ego", lm, rl)
    with pytest.raises(UserError, match="not among"):
        select_adversary("cut_in", states, "nobody", lm, rl)
    with pytest.raises(UserError, match="min_gap"):
        select_adversary("lead_brake", states, "ego", lm, rl, min_gap=30.0, max_gap=10.0)
    with pytest.raises(UserError, match="horizon"):
        select_adversary("intersection", states, "ego", lm, rl, horizon=0.0)
    assert set(RULES) == {"cut_in", "lead_brake", "combined", "intersection"}
