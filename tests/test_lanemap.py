"""LaneMap geometry against its own inverse maps and against sumolib's answers."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import shapely
import sumolib

from networks import PRESETS, LaneMap, main_route, resolve_network
from networks.highway import HighwayParams

pytestmark = pytest.mark.filterwarnings("ignore:Module 'rtree' not available")


@pytest.fixture(scope="session")
def net_path(private_cache):
    return lambda name: resolve_network(name)


@pytest.fixture(scope="session")
def curved(net_path) -> LaneMap:
    return LaneMap.from_net(net_path("highway-curved"))


@pytest.fixture(scope="session")
def grid(net_path) -> LaneMap:
    return LaneMap.from_net(net_path("urban-grid"))


def _points_on_lanes(lm: LaneMap, n: int, seed: int, internal: bool = False, d_frac: float = 0.95):
    rng = np.random.default_rng(seed)
    pool = np.flatnonzero((lm.length > 1.0) & (internal | ~lm.is_internal))
    lanes = rng.choice(pool, n)
    s = rng.uniform(0.0, lm.length[lanes])
    d = rng.uniform(-1.0, 1.0, n) * lm.width[lanes] / 2 * d_frac
    xy, heading = lm.to_xy(lanes, s, d)
    return lanes, s, d, xy, heading


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


@pytest.mark.parametrize("which", ["curved", "grid"])
def test_frenet_round_trip(which, curved, grid):
    lm = {"curved": curved, "grid": grid}[which]
    lanes, s, d, xy, _h = _points_on_lanes(lm, 5000, seed=1, internal=True)
    s2, d2 = lm.frenet(xy, lanes)
    back, _ = lm.to_xy(lanes, s2, d2)
    assert np.abs(back - xy).max() < 0.01
    # (s, d) itself is unique except on tight internal curves, where a point may be nearer another piece
    unique = ~lm.is_internal[lanes] if which == "grid" else np.ones(lanes.size, bool)
    assert np.abs(s2 - s)[unique].max() < 0.01 and np.abs(d2 - d)[unique].max() < 0.01


def test_frenet_round_trip_off_the_lane(curved):
    """Points anywhere near the road, including several lanes away from the lane asked about."""
    rng = np.random.default_rng(2)
    lanes, _s, _d, xy, _h = _points_on_lanes(curved, 3000, seed=3)
    p = xy + rng.normal(0.0, 4.0, xy.shape)
    s, d = curved.frenet(p, lanes)
    back, _ = curved.to_xy(lanes, s, d)
    assert np.abs(back - p).max() < 0.01
    lanes2, s2, d2 = curved.locate(p)
    ok = lanes2 >= 0
    back2, _ = curved.to_xy(lanes2[ok], s2[ok], d2[ok])
    assert np.abs(back2 - p[ok]).max() < 0.01


def test_heading_continuous_along_main_road(curved, net_path):
    for edge_lane in range(3):
        path = curved.route_path(curved.lanes_of("main.0")[edge_lane], 1e9)
        heads, pts = [], []
        for lane in path:
            s = np.arange(0.0, curved.length[lane], 0.25)
            xy, h = curved.to_xy(np.full(s.size, lane), s, np.zeros(s.size))
            assert np.abs(_wrap(np.diff(h))).max(initial=0.0) < 0.002  # curvature 1/800 m: 0.0003 rad per step
            heads.append(h)
            pts.append(xy)
        h = np.concatenate(heads)
        assert np.abs(_wrap(np.diff(h))).max() < 0.05  # across lane joins: netconvert's junction geometry
        xy = np.concatenate(pts)
        step = np.diff(xy, axis=0)
        fd = np.arctan2(step[:, 1], step[:, 0])
        keep = np.linalg.norm(step, axis=1) > 0.05
        assert np.abs(_wrap(fd - h[:-1])[keep]).max() < 0.02
        assert curved.heading_at([path[0]], [0.0])[0] == pytest.approx(0.0, abs=1e-6)  # the road starts east


def test_match_agrees_with_sumolib(net_path):
    for name in ("highway-curved", "highway-onramp", "urban-grid"):
        path = net_path(name)
        lm = LaneMap.from_net(path)
        net = sumolib.net.readNet(str(path))  # normal lanes only
        lanes, _s, _d, xy, heading = _points_on_lanes(lm, 150, seed=4, d_frac=0.9)
        ours = lm.match(xy, heading)
        ours_no_heading = lm.match(xy)
        for i, (x, y) in enumerate(xy):
            found = sorted(net.getNeighboringLanes(x, y, 4.0), key=lambda pair: pair[1])
            if len(found) > 1 and found[1][1] - found[0][1] < 1e-3:
                continue  # a tie: either answer is right
            assert lm.lane_ids[ours[i]] == found[0][0].getID()
            assert lm.lane_ids[ours_no_heading[i]] == found[0][0].getID()


def test_match_prefers_heading_and_returns_minus_one_far_away(grid):
    lanes, _s, _d, xy, heading = _points_on_lanes(grid, 300, seed=5, d_frac=0.5)
    reverse = grid.match(xy, heading + np.pi)
    lane_dir = grid.heading_at(reverse, grid.frenet(xy, reverse)[0])
    assert np.all(np.cos(lane_dir - (heading + np.pi)) > 0.0)
    assert (grid.match(np.array([[-500.0, -500.0]])) == -1).all()
    assert grid.match(np.zeros((0, 2))).shape == (0,)
    s, d = grid.frenet(np.array([[0.0, 0.0]]), np.array([-1]))
    assert np.isnan(s).all() and np.isnan(d).all()


def test_neighbours_rightmost_is_lane_zero(net_path):
    for name, params in PRESETS.items():
        if not isinstance(params, HighwayParams):
            continue
        lm = LaneMap.from_net(net_path(name))
        lanes = lm.lanes_of("main.0")
        assert list(lm.lane_index[lanes]) == list(range(params.lanes))
        assert lm.right[lanes[0]] == -1 and lm.left[lanes[-1]] == -1
        assert list(lm.left[lanes[:-1]]) == list(lanes[1:])
        assert list(lm.right[lanes[1:]]) == list(lanes[:-1])
        # lane 0 really is on the right of lane 1 (d < 0 relative to it)
        _s, d = lm.frenet(lm.centerline(lanes[0])[1:2], lanes[1:2])
        assert d[0] == pytest.approx(-params.lane_width, abs=0.01)


def test_route_path_reaches_last_main_edge(net_path):
    for name, params in PRESETS.items():
        if not isinstance(params, HighwayParams):
            continue
        path = net_path(name)
        lm = LaneMap.from_net(path)
        edges = main_route(lm)
        route = lm.route_path(lm.lanes_of(edges[0])[-1], 1e9)  # leftmost lane
        assert lm.edge_ids[lm.edge_of[route[-1]]] == edges[-1]
        assert all(lm.is_internal[route[1::2]]) and not any(lm.is_internal[route[::2]])
        for a, b in zip(route, route[1:]):
            assert b in lm.successors[a] and a in lm.predecessors[b]
    short = lm.route_path(lm.lanes_of("main.0")[0], 100.0)
    assert lm.length[short].sum() >= 100.0 and len(short) == 1


def test_route_path_in_grid_goes_straight(grid):
    start = grid.index["A1A0_0"] if "A1A0_0" in grid.index else int(np.flatnonzero(~grid.is_internal)[0])
    route = grid.route_path(start, 400.0)
    normal = [i for i in route if not grid.is_internal[i]]
    assert len(normal) >= 2
    turn = _wrap(grid.heading_end[normal[-1]] - grid.heading_start[normal[0]])
    assert abs(turn) < 0.05


def test_internal_lane_chains(grid):
    near = grid.lanes_near(np.array([370.0, 370.0]), 120.0)
    some = [int(i) for i in near if not grid.is_internal[i] and grid.successors[i].size][:20]
    assert some
    for lane in some:
        for nxt in grid.successors[lane]:
            assert grid.is_internal[nxt]  # normal -> internal -> ... -> normal
            hops, cur = 0, int(nxt)
            while grid.is_internal[cur]:
                cur, hops = int(grid.successors[cur][0]), hops + 1
            assert hops <= 2 and not grid.is_internal[cur]


def test_contains_lanes_near_sample_polygon(curved):
    lanes, s, d, xy, _h = _points_on_lanes(curved, 200, seed=6, d_frac=0.9)
    assert curved.contains(xy, lanes).all()
    out, _ = curved.to_xy(lanes, s, d + np.sign(d + 1e-9) * curved.width[lanes])
    assert not curved.contains(out, lanes).any()
    lane = int(lanes[0])
    near = curved.lanes_near(xy[0], 4.0)
    assert lane in near
    neighbours = {lane, *[int(n) for n in (curved.left[lane], curved.right[lane]) if n >= 0]}
    assert set(curved.lanes_near(xy[0], 3.5 + 2.0).tolist()) >= neighbours
    pts = curved.sample(lane, 0.0, curved.length[lane], 11)
    assert pts.shape == (11, 2)
    assert pts[0] == pytest.approx(curved.centerline(lane)[0], abs=1e-6)
    assert pts[-1] == pytest.approx(curved.centerline(lane)[-1], abs=1e-6)
    poly = curved.polygon(lane)
    assert poly.area == pytest.approx(curved.length[lane] * curved.width[lane], rel=0.01)
    behind, heading = curved.to_xy([lane], [-5.0], [0.0])
    assert np.linalg.norm(behind[0] - curved.centerline(lane)[0]) == pytest.approx(5.0, abs=1e-6)
    assert heading[0] == pytest.approx(curved.heading_start[lane])


def test_drivable_area_signed_distance(curved):
    lanes, _s, _d, xy, _h = _points_on_lanes(curved, 100, seed=7, d_frac=0.5)
    assert (curved.signed_distance_to_road(xy) > 0.0).all()
    x0, y0, x1, y1 = curved.bounds
    assert x0 < x1 and y0 < y1
    off, _ = curved.to_xy(lanes, np.full(100, 10.0), np.full(100, 30.0 + 3.0 * 3.5))
    sd = curved.signed_distance_to_road(off)
    assert (sd < 0.0).all()
    exact = -np.array([curved.drivable_area.exterior.distance(shapely.Point(p)) for p in off[:10]])
    assert sd[:10] == pytest.approx(exact, abs=0.01)


def test_signed_distance_matches_shapely(grid):
    rng = np.random.default_rng(8)
    x0, y0, x1, y1 = grid.bounds
    p = rng.uniform([x0, y0], [x1, y1], (400, 2))
    area = grid.drivable_area
    exact = shapely.distance(area.boundary, shapely.points(p))
    exact = np.where(shapely.contains_xy(area, p[:, 0], p[:, 1]), exact, -exact)
    assert grid.signed_distance_to_road(p) == pytest.approx(exact, abs=0.01)


def test_from_net_cached_per_mtime(net_path, tmp_path):
    copy = tmp_path / "copy.net.xml"
    copy.write_bytes(Path(net_path("highway-2lane")).read_bytes())
    a = LaneMap.from_net(copy)
    assert LaneMap.from_net(str(copy)) is a
    os.utime(copy, ns=(0, a_stat := copy.stat().st_mtime_ns + 10**9))
    assert copy.stat().st_mtime_ns == a_stat
    assert LaneMap.from_net(copy) is not a
