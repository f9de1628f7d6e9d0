"""The intersection adversary's energies on a real network: time the crossing along its own lane path."""
from __future__ import annotations

import numpy as np
import torch

from networks.lanemap import LaneMap
from networks.presets import resolve_network
from planners.guidance.energies.base import GuidanceScene
from planners.guidance.energies.crossing import CrossingTime, OwnLane
from planners.guidance.geometry import project, scene_from_lanemap
from sumo_bridge.frames import points_into

DT = 0.1


def _junction_scene(adv_back: float):
    """Ego 40 m before the urban grid's junction B1 at 10 m/s; a crossing car `adv_back` m before it at 5 m/s."""
    lm = LaneMap.from_net(resolve_network("urban-grid"))
    ego_lane, adv_lane = lm.index["A1B1_0"], lm.index["B0B1_0"]
    (exy, eh), (axy, ah) = (lm.to_xy(np.array([i]), np.array([lm.length[i] - back]), np.zeros(1))
                            for i, back in ((ego_lane, 40.0), (adv_lane, adv_back)))
    origin = np.array([exy[0, 0], exy[0, 1], eh[0]])
    smap = scene_from_lanemap(lm, origin)
    a = points_into(axy, origin)[0]
    rel = float(ah[0] - eh[0])
    cur = torch.tensor([[0.0, 0.0, 1.0, 0.0], [a[0], a[1], np.cos(rel), np.sin(rel)]], dtype=torch.float64)
    vel = torch.tensor([[10.0, 0.0], [5.0 * np.cos(rel), 5.0 * np.sin(rel)]], dtype=torch.float64)
    sc = GuidanceScene(cur, vel, torch.ones(2, dtype=torch.bool), torch.full((2,), 4.5, dtype=torch.float64),
               torch.full((2,), 1.8, dtype=torch.float64), smap, DT)
    k = torch.arange(1, 81, dtype=torch.float64)[:, None] * DT
    traj = torch.zeros(1, 2, 80, 4, dtype=torch.float64)
    for r in range(2):
        traj[0, r, :, :2] = cur[r, :2] + k * vel[r]
        traj[0, r, :, 2:] = cur[r, 2:]
    return sc, traj


def test_a_late_crossing_car_is_sped_up_along_its_own_lane_and_left_alone_once_past():
    sc, traj = _junction_scene(adv_back=30.0)
    e = CrossingTime(agent=1, lead=10)
    e.update(sc)
    assert e.active
    k, point = e._target
    # the ego needs ~ (40 + half the junction) m at 10 m/s: its arrival minus 1 s, in steps
    assert 30 <= k <= 45 and np.hypot(*point.numpy()) < 60.0
    t = traj.clone().requires_grad_(True)
    energy = e(t, sc)
    assert float(energy.detach()) > 0.1  # at 5 m/s the car is late
    (g,) = torch.autograd.grad(energy.sum(), t)
    assert not g[0, 0].any()  # only the adversary row moves
    step = -g[0, 1, :, :2]
    heading = sc.current[1, 2:]
    along = step @ heading
    across = step[:, 0] * heading[1] - step[:, 1] * heading[0]
    assert float(along.sum()) > 0 and float(across.abs().max()) < 1e-9  # forward, along its path only
    # past the crossing: done for good
    sc_past, _ = _junction_scene(adv_back=-8.0)  # in the junction, at the crossing
    e.update(sc_past)
    assert not e.active and e.passed
    e.update(sc)
    assert not e.active  # latched
    e.reset()
    e.update(sc)
    assert e.active


def test_own_lane_pulls_a_swerving_adversary_back_to_its_lane_path():
    sc, traj = _junction_scene(adv_back=30.0)
    e = OwnLane(agent=1)
    e.update(sc)
    on_lane = float(e(traj, sc))
    swerved = traj.clone()
    swerved[0, 1, :, :2] += 2.0 * torch.tensor([-float(sc.current[1, 3]), float(sc.current[1, 2])])
    assert on_lane < 1e-3 and float(e(swerved, sc)) > 1.0
    c = sc.current[1].numpy()
    path = sc.map.path_of(c[:2], float(np.arctan2(c[3], c[2])))
    dist, _ = project(path, traj[0, 1, :30, :2].float())
    assert float(dist.max()) < 0.5  # the path runs through the car's straight approach


def test_a_dps_step_whose_terms_are_all_idle_leaves_the_sample_alone():
    """Crossing not yet timed and no bystander to avoid: both return zeros without a graph (was a fault)."""
    from planners.guidance.composition import Weighted
    from planners.guidance.dps import guidance_step
    from planners.guidance.energies import CollisionAvoidance
    from planners.diffusion.normalise import traj_to_model

    sc, traj = _junction_scene(adv_back=30.0)
    idle = Weighted([(1.0, CrossingTime(agent=1)), (1.0, CollisionAvoidance(agent=1, lateral=False))])
    x0 = traj_to_model(traj.float())
    out = guidance_step(x0, idle, sc.to(torch.float32), (1,), lr=0.3)
    assert torch.equal(out, x0)



def test_a_pose_on_overlapping_junction_lanes_keeps_the_path_it_was_given():
    """Inside a junction the internal lanes of a straight run and of a turn start together: matching a pose afresh
    may give either, plan after plan. With the lanes of last plan's path preferred, a pose on them keeps that path;
    a pose no longer on them is matched afresh."""
    lm = LaneMap.from_net(resolve_network("urban-grid"))
    turn, straight = (int(j) for j in lm.successors[lm.index["B0B1_0"]])  # :B1_8_0 (right), :B1_9_0
    xy, h = lm.to_xy(np.array([straight]), np.array([1.0]), np.zeros(1))  # 1 m in: on both internal lanes
    assert lm.contains(np.repeat(xy, 2, axis=0), np.array([turn, straight])).all()
    origin = np.array([xy[0, 0], xy[0, 1], h[0]])
    smap = scene_from_lanemap(lm, origin)
    fresh = smap.path_of(np.zeros(2), 0.0)
    for lane in (turn, straight):
        last = smap.path_of(*points_into(lm.to_xy(np.array([lane]), np.array([0.5]), np.zeros(1))[0], origin), 0.0)
        assert lane in last.lanes
        kept = smap.path_of(np.zeros(2), 0.0, last.lanes)
        assert lane in kept.lanes and ({turn, straight} - {lane}).isdisjoint(kept.lanes)
    assert smap.path_of(np.zeros(2), 0.0, (lm.index["A1B1_0"],)).lanes == fresh.lanes  # not on it: afresh
