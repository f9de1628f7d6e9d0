"""Lane-bound adversary plans (scenarios/stress/lane_bound.py) on the urban grid's junction B1: the plan's progress,
driven along the car's own lane path, whatever the sampled row did sideways."""
from __future__ import annotations

import numpy as np

from networks.lanemap import LaneMap
from networks.presets import resolve_network
from planners.diffusion.stitch import forward_headings
from scenarios.stress.lane_bound import bind_to_lanes, lane_path_of
from sumo_bridge.trajectory import Trajectory

DT = 0.1


def _approach(offset: float = 0.0):
    """(lane map, the car's lane path, its pose): 30 m before B1 on B0B1_0, `offset` m left of the centreline."""
    lm = LaneMap.from_net(resolve_network("urban-grid"))
    lane = lm.index["B0B1_0"]
    xy, h = lm.to_xy(np.array([lane]), np.array([lm.length[lane] - 30.0]), np.array([offset]))
    lanes = lane_path_of(lm, xy[0, 0], xy[0, 1], h[0])
    return lm, lanes, xy[0], float(h[0])


def _plan(xy, heading, steps_xy: np.ndarray) -> Trajectory:
    """A box-centre plan from the pose along world-frame steps [T, 2], headed as a stitched row is (a step back
    keeps the heading before it)."""
    pts = np.vstack([xy, xy + np.cumsum(steps_xy, axis=0)])
    head = np.concatenate([[heading], forward_headings(steps_xy, np.full(len(steps_xy), heading), heading)])
    return Trajectory(t=DT * np.arange(len(pts)), x=pts[:, 0], y=pts[:, 1], heading=np.unwrap(head), frame="world")


def _offsets(lm, lanes, traj):
    """Each point's distance from the nearest lane of the path."""
    xy = np.stack([traj.x, traj.y], -1)
    return np.min([np.abs(lm.frenet(xy, np.full(len(xy), i))[1]) for i in lanes], axis=0)


def test_a_swerving_plan_keeps_its_progress_and_drives_its_lane():
    lm, lanes, xy, h = _approach(offset=0.6)
    assert lanes[0] == lm.index["B0B1_0"] and len(lanes) > 2  # through the junction and on
    ahead = np.array([np.cos(h), np.sin(h)])
    left = np.array([-ahead[1], ahead[0]])
    steps = np.tile(0.5 * ahead, (80, 1)) + np.where(np.arange(80)[:, None] < 40, 0.15, -0.05) * left  # 6 m aside
    plan = _plan(xy, h, steps)
    bound = bind_to_lanes(plan, lm, lanes)
    assert bound.x[0] == plan.x[0] and bound.y[0] == plan.y[0]
    off = _offsets(lm, lanes, bound)
    assert off[0] > 0.5 and off[31:].max() < 1e-6 and np.all(np.diff(off[:31]) <= 1e-9)  # the offset fades out
    assert _offsets(lm, lanes, plan).max() > 5.0
    along = np.hypot(np.diff(bound.x), np.diff(bound.y)).sum()
    assert abs(along - 0.5 * 80) < 1.0  # its progress along its own heading, 5 m/s for 8 s
    assert np.abs(np.diff(bound.heading)).max() < 0.2  # no kinks: the tracker's feed-forward stays calm


def test_a_plan_that_steps_back_waits_without_turning():
    lm, lanes, xy, h = _approach()
    ahead = np.array([np.cos(h), np.sin(h)])
    steps = np.vstack([np.tile(0.3 * ahead, (20, 1)), np.tile(-0.3 * ahead, (60, 1))])  # 6 m on, then back
    bound = bind_to_lanes(_plan(xy, h, steps), lm, lanes)
    step = np.hypot(np.diff(bound.x), np.diff(bound.y))
    assert abs(step[:20].sum() - 6.0) < 0.1 and step[20:].max() < 1e-9  # it goes on, then waits
    assert np.abs(bound.heading - h).max() < 1e-6  # facing its way throughout


def test_the_lane_path_is_kept_on_overlapping_junction_lanes():
    lm, _, _, _ = _approach()
    turn, straight = (int(j) for j in lm.successors[lm.index["B0B1_0"]])
    xy, h = lm.to_xy(np.array([straight]), np.array([1.0]), np.zeros(1))  # on both internal lanes
    for lane in (turn, straight):
        kept = lane_path_of(lm, xy[0, 0], xy[0, 1], h[0], (lm.index["B0B1_0"], lane))
        assert kept[0] == lane


def test_the_intersection_adversary_stays_on_its_lanes_in_closed_loop(tmp_path):
    """The urban grid's library scene, real SUMO, the IDM ego: the lane-bound adversary is taken over, never taken
    out of SUMO for being on no lane (10 of 21 library runs before), and never turns round."""
    from scenarios.stress.runner import run_scene
    from scenarios.stress.spec import load_scenario
    from sumo_bridge.runlog import ROLE_ADVERSARY, RunLog

    scn = load_scenario("intersection-grid").with_seed(0).with_duration(6.0)
    assert scn.adversary.lane_bound
    record = run_scene(scn, "idm", tmp_path)
    assert "skipped" not in record, record.get("skipped")
    adv = tmp_path / record["adv"]["run"]
    log = RunLog.load(adv / "runlog.npz")
    kinds = [e["kind"] for e in log.events]
    assert "adversary_takeover" in kinds and "adversary_removed" not in kinds
    a = int(np.flatnonzero(log.role == ROLE_ADVERSARY)[0])
    on = np.isfinite(log.x[:, a])
    assert on.sum() == log.num_steps
    lm = LaneMap.from_net(resolve_network("urban-grid"))
    xy = np.stack([log.x[:, a], log.y[:, a]], -1)
    _, _, d = lm.locate(xy, log.heading[:, a])
    assert np.nanmax(np.abs(d)) < 1.0  # box centre within a metre of a lane centreline it faces
    assert np.ptp(np.unwrap(log.heading[:, a])) < 2.0  # at most one turn, never round
