"""The observation builder: layout, ego frame, masks, and the same result live and from a saved log."""
from __future__ import annotations

import numpy as np
import pytest

from networks.lanemap import LaneMap
from networks.presets import resolve_network
from networks.routes import main_route, route_lanes
from sumo_bridge.history import AgentHistory
from sumo_bridge.observation import ObservationBuilder, ObservationConfig, observed_route
from sumo_bridge.states import VehicleStates
from sumo_bridge.vehicle import VehicleParams


@pytest.fixture(scope="module")
def setting():
    lm = LaneMap.from_net(resolve_network("highway-3lane"))
    edges = main_route(lm)
    lane1 = lm.index[f"{edges[0]}_1"]
    return lm, route_lanes(lm, edges), lane1


def _history(lm, lane1, steps=30):
    """Ego on lane 1 at 20 m/s, a leader 25 m ahead and a car on the left lane, all straight."""
    h = AgentHistory(0.1)
    left = lm.left[lane1]
    for k in range(steps):
        s = 100.0 + 2.0 * k
        xy, hd = lm.to_xy(np.array([lane1, lane1, left]), np.array([s, s + 25.0, s - 5.0]), np.zeros(3))
        ids = ["ego", "lead", "left"] if k >= 10 else ["ego", "lead"]  # "left" appears later
        n = len(ids)
        h.append(0.1 * k, VehicleStates(ids, xy[:n, 0], xy[:n, 1], hd[:n], np.full(n, 20.0), np.zeros(n),
                                        np.array([5.176, 4.8, 4.8])[:n], np.array([2.297, 1.9, 1.9])[:n]))
    return h


def test_layout_and_ego_frame(setting):
    lm, route, lane1 = setting
    obs = ObservationBuilder(lm).build(_history(lm, lane1), "ego", route)
    cfg = ObservationConfig()
    assert obs.neighbor_agents_past.shape == (cfg.num_neighbors, cfg.past_frames, 11)
    assert obs.lanes.shape == (cfg.num_lanes, cfg.lane_points, 12)
    assert obs.route_lanes.shape == (cfg.num_route_lanes, cfg.lane_points, 12)
    assert obs.static_objects.shape == (5, 10) and obs.lanes_speed_limit.shape == (cfg.num_lanes, 1)
    assert obs.neighbor_ids == ["left", "lead"] and obs.neighbor_mask.sum() == 2  # nearest first
    lead_now = obs.neighbor_agents_past[1, -1]
    offset = VehicleParams().center_offset  # the frame's origin is the ego's rear axle
    assert lead_now[0] == pytest.approx(25.0 + offset, abs=0.05) and abs(lead_now[1]) < 0.05
    assert lead_now[4] == pytest.approx(20.0, abs=1e-6) and abs(lead_now[5]) < 1e-6  # vx, vy
    left_now = obs.neighbor_agents_past[0, -1]
    assert left_now[1] == pytest.approx(lm.width[lane1], abs=0.05)  # one lane to the left
    # "left" was seen for 20 frames of 21: the missing oldest frame is padded with its earliest state
    np.testing.assert_allclose(obs.neighbor_agents_past[0, 0], obs.neighbor_agents_past[0, 1])
    assert obs.neighbor_agents_past[0, 0, 0] == pytest.approx((120.0 - 5.0) - 158.0 + offset, abs=0.05)  # frame 10
    assert not obs.neighbor_agents_past[2:].any() and not obs.lanes[~obs.lane_mask].any()
    assert obs.lane_mask.sum() > 10 and obs.route_mask.any()
    # lane points lie within the radius, speed limits filled, directions point forward on lane 1
    assert np.all(np.abs(obs.lanes[obs.lane_mask, :, :2]) <= 100.0 + 20.0)
    assert (obs.lanes_speed_limit[obs.lane_mask] > 0).all()
    # round trip of the frame transform
    np.testing.assert_allclose(obs.to_world(np.zeros(2)), obs.origin[:2])


def test_same_observation_from_a_saved_log(setting):
    lm, route, lane1 = setting
    live = _history(lm, lane1)
    b = ObservationBuilder(lm)
    arrays = live.trimmed()
    rebuilt = AgentHistory.from_arrays(0.1, live.ids, arrays.pop("t"), arrays.pop("length"), arrays.pop("width"),
                                       **arrays)
    for step in (5, 29):
        a, c = b.build(live, "ego", route, step=step), b.build(rebuilt, "ego", route, step=step)
        np.testing.assert_array_equal(a.neighbor_agents_past, c.neighbor_agents_past)
        np.testing.assert_array_equal(a.lanes, c.lanes)
        np.testing.assert_array_equal(a.ego_state, c.ego_state)


def test_history_grows_past_any_capacity():
    h = AgentHistory(0.1, capacity_steps=2, capacity_agents=2)
    for k in range(5):
        n = 10 * (k + 1)  # more new agents at once than double the capacity
        ids = [f"v{i}" for i in range(n)]
        h.append(0.1 * k, VehicleStates(ids, np.arange(n, dtype=float), np.zeros(n), np.zeros(n), np.ones(n),
                                        np.zeros(n), np.full(n, 4.0), np.full(n, 2.0)))
    arrays = h.trimmed()
    assert arrays["x"].shape == (5, 50) and np.isnan(arrays["x"][0, 10:]).all() and arrays["x"][4, 49] == 49.0


def test_route_at_a_junction_entrance_follows_the_route_not_the_nearest_internal_lane():
    """Where a junction's straight and turning internal lanes start at one stop line, a pose there lies on both;
    naming the nearer (the turn) would tell a straight-on ego to turn."""
    lm = LaneMap.from_net(resolve_network("urban-grid"))
    exits = {}  # internal lane leaving A0A1_0 -> the edge it leads onto
    for j in lm.successors[lm.index["A0A1_0"]]:
        nxt = int(j)
        while lm.is_internal[nxt]:
            nxt = int(lm.successors[nxt][0])
        exits[int(j)] = lm.edge_ids[lm.edge_of[nxt]]
    assert len(exits) >= 2 and "A1A2" in exits.values()  # straight on and at least one turn
    cfg = ObservationConfig(route_mode="lane")
    for via, target in exits.items():
        for other in (j for j in exits if j != via):
            # 2 m past the stop line, 60 % of the way across to the other lane's centreline: nearer the other
            (a, b), hd = lm.to_xy(np.array([via, other]), np.full(2, 2.0), np.zeros(2))
            pose = a + 0.6 * (b - a)
            assert lm.contains(np.stack([pose, pose]), np.array([via, other])).all()
            shown = observed_route(cfg, lm, pose, hd[:1], route_lanes(lm, ["A0A1", target])).tolist()
            assert shown[0] == via and lm.edge_ids[lm.edge_of[shown[1]]] == target, [lm.lane_ids[i] for i in shown]
            assert other not in shown


def test_the_lanes_within_reach_are_those_a_full_scan_keeps():
    """LaneSegments.near (a grid of the segments' centres) hands `_lanes` a subset of the segments with every one
    a full scan would keep: the lane and route features are the same arrays, anywhere on or off the network."""
    lm = LaneMap.from_net(resolve_network("urban-grid"))
    b = ObservationBuilder(lm)
    cfg = b.config
    seg = b.segments_for(cfg)
    links = np.zeros(len(lm.signals), np.int8)
    every = np.arange(len(seg.lane))
    route = np.flatnonzero(np.isin(seg.lane, route_lanes(lm, main_route(lm))))
    rng = np.random.default_rng(0)
    lo, hi = seg.points.reshape(-1, 2).min(0) - 60.0, seg.points.reshape(-1, 2).max(0) + 60.0
    for _ in range(100):
        x, y, h = *rng.uniform(lo, hi), rng.uniform(-np.pi, np.pi)
        origin, c, s = np.array([x, y, h]), np.cos(h), np.sin(h)
        near = seg.near(origin[:2], cfg.radius)
        assert len(near) < len(every)
        for cand, sub, n in ((every, near, cfg.num_lanes), (route, route[np.isin(route, near)], cfg.num_route_lanes)):
            full = b._lanes(cfg, seg, cand, n, origin, c, s, links)
            part = b._lanes(cfg, seg, sub, n, origin, c, s, links)
            assert all(np.array_equal(a, p) for a, p in zip(full, part))
