"""Energies: hand-computed values and autograd gradients against central finite differences (float64)."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from planners.guidance.composition import Sequence, Weighted
from planners.guidance.energies import TTC, Braking, CollisionAvoidance, DrivableArea, LaneChange, TargetSpeed, combined
from planners.guidance.energies.braking import braking_profile
from planners.guidance.energies.ttc import closest_approach
from planners.guidance.geometry import project, signed_distance

from .guidance_helpers import constant_velocity, fd_check, scene, straight_map

torch.set_num_threads(1)


def test_target_speed_value_and_gradient():
    sc = scene([(0, 0)], [10.0])
    traj = constant_velocity(sc)
    assert float(TargetSpeed(5.0, 8.0)(traj, sc)) == pytest.approx(4.0, rel=1e-4)  # (10 - 8)^2
    assert float(TargetSpeed(5.0, 12.0)(traj, sc)) == pytest.approx(0.0, abs=1e-8)  # inside the band
    assert float(TargetSpeed(12.0, 15.0)(traj, sc)) == pytest.approx(4.0, rel=1e-4)  # (12 - 10)^2
    wobble = traj + 0.05 * torch.randn(traj.shape, generator=torch.Generator().manual_seed(0), dtype=traj.dtype)
    fd_check(lambda t: TargetSpeed(5.0, 8.0, settle_s=1.0)(t, sc), wobble)


def test_ttc_closest_approach_and_gradient():
    t, d = closest_approach(torch.tensor([20.0, 3.0]), torch.tensor([-10.0, 0.0]))
    assert float(t) == pytest.approx(2.0) and float(d) == pytest.approx(3.0, abs=1e-5)
    t, d = closest_approach(torch.tensor([20.0, 0.0]), torch.tensor([10.0, 0.0]))  # moving apart: now is closest
    assert float(t) == 0.0 and float(d) == pytest.approx(20.0, abs=1e-5)
    sc = scene([(0, 0), (40, 3.5)], [25.0, 20.0])
    traj = constant_velocity(sc)
    e = TTC(1, lead=10)
    val = e(traj, sc)
    # the neglog form keeps a usable gradient at highway range, where the paper's exp form has none
    g = fd_check(lambda x: e(x, sc), traj)
    assert g[0, 1, :, :2].abs().max() > 1e-3
    far = constant_velocity(scene([(0, 0), (60, 20)], [25.0, 25.0]))
    gexp = torch.autograd.grad(TTC(1, form="exp")(far.requires_grad_(True), scene([(0, 0), (60, 20)], [25.0, 25.0])).sum(), far)[0]
    assert gexp.abs().max() < 1e-20
    assert math.isfinite(float(val))


def test_lane_change_value_trigger_and_gradient():
    sc = scene([(0, 0), (20, 3.5)], [25.0, 25.0])
    traj = constant_velocity(sc)
    e = LaneChange(1, trigger_distance=10.0)
    e.update(sc)
    assert not e.active and float(e(traj, sc)) == 0.0  # 20 m away: not yet triggered
    near = scene([(0, 0), (8, 3.5)], [25.0, 25.0])
    e.update(near)
    e.update(sc)  # one-shot: stays active when the gap opens again
    assert e.active and float(e(traj, sc)) == pytest.approx(3.5 ** 2, rel=1e-6)
    fd_check(lambda t: e(t, sc), constant_velocity(sc, lateral=[0.0, -2.0]))


def test_braking_profile_value_and_gradient():
    v, s = braking_profile(20.0, 3.0, 5.0, 80, 0.1)
    assert float(v[0]) == pytest.approx(19.7) and float(v[-1]) == pytest.approx(5.0)
    assert float(s[-1]) == pytest.approx(float((v * 0.1).sum()))
    sc = scene([(0, 0), (30, 0)], [20.0, 20.0])
    e = Braking(1, decel=0.0, v_min=19.0, keep_in_lane=0.0)
    e.update(sc)
    assert e.active and e.v_star == pytest.approx(20.0)
    traj = constant_velocity(sc)
    assert float(e(traj, sc)) == pytest.approx(0.0, abs=1e-10)  # on the profile
    fast = constant_velocity(scene([(0, 0), (30, 0)], [20.0, 21.0]))
    k = torch.arange(1, 81, dtype=torch.float64)
    assert float(e(fast, sc)) == pytest.approx(float(((0.1 * k) ** 2).mean()), rel=1e-6)  # 1 m/s too fast
    slow = constant_velocity(scene([(0, 0), (30, 0)], [20.0, 15.0]))
    assert float(e(slow, sc)) == 0.0  # never pushes a slower vehicle on
    e.update(sc)  # the latched v* drops by decel * plan_dt per plan (0 here)
    e2 = Braking(1, decel=3.0, v_min=5.0)
    e2.update(sc)
    e2.update(sc)
    assert e2.v_star == pytest.approx(19.7)
    off = constant_velocity(sc, lateral=[0.0, 1.0])
    fd_check(lambda t: e2(t, sc), off)
    held = Braking(1, decel=0.0, v_min=19.0, keep_in_lane=0.0, hold=True)
    held.update(sc)
    assert float(held(slow, sc)) == pytest.approx(float(((0.5 * k) ** 2).mean()), rel=1e-6)  # 5 m/s too slow
    assert float(held(fast, sc)) == pytest.approx(float(e(fast, sc)), rel=1e-9)  # ahead: as without hold
    fd_check(lambda t: held(t, sc), slow)


def test_a_braking_ramp_builds_up_at_its_jerk_and_replans_continue_it():
    v, _ = braking_profile(20.0, 4.0, 0.0, 30, 0.1, jerk=2.0)
    t = 0.1 * torch.arange(1, 31, dtype=torch.float64)
    lost = torch.where(t <= 2.0, t * t, 4.0 * t - 4.0)  # jerk t^2 / 2 up to decel / jerk = 2 s, then decel t
    assert torch.allclose(20.0 - v, lost, atol=1e-9)
    a = -torch.diff(torch.cat([torch.tensor([20.0], dtype=torch.float64), v])) / 0.1
    assert float(a.max()) <= 4.0 + 1e-9 and float(torch.diff(a).abs().max()) <= 2.0 * 0.1 + 1e-9  # no step
    sc = scene([(0, 0), (30, 0)], [20.0, 20.0])
    e = Braking(1, decel=4.0, v_min=0.0, jerk=2.0, drop=3.0, plan_dt=0.5, always=True)
    speeds = []
    for _ in range(5):  # a replan every 0.5 s continues the one ramp, and stops at the trigger speed less `drop`
        e.update(sc)
        speeds.append(e.v_star)
    assert speeds == pytest.approx([20.0, 20.0 - 0.25, 20.0 - 1.0, 20.0 - 2.25, 17.0])  # 2 t^2, floored
    assert float(e.profile(80, 0.1)[0].min()) == pytest.approx(17.0)


def test_a_new_adversary_plan_starts_along_the_one_in_force():
    from planners.diffusion.stitch import hand_over
    from sumo_bridge.trajectory import Trajectory

    t = 0.1 * np.arange(81)
    old = Trajectory(t, 20.0 * t, np.zeros_like(t), np.zeros_like(t), "world")
    new = Trajectory(t, 4.0 + 15.0 * t, np.full_like(t, 1.0), np.full_like(t, 0.1), "world")
    out = hand_over(new, old, 0.2, 1.0)
    assert out.x[0] == pytest.approx(4.0) and out.y[0] == pytest.approx(0.0)  # where the old plan is now
    assert np.allclose(out.x[10:], new.x[10:]) and np.allclose(out.heading[10:], 0.1)  # the new one from 1 s on
    assert np.allclose(out.y[:11], np.linspace(0.0, 1.0, 11))
    assert hand_over(new, old, 0.2, 0.0) is new


def test_drivable_area_value_and_gradient():
    sc = scene([(0, 0)], [10.0])
    smap = straight_map()
    pts = torch.tensor([[0.0, 0.0], [0.0, 5.25], [0.0, 6.25], [0.0, 1.75]], dtype=torch.float64)
    assert smap.signed_distance(pts).tolist() == pytest.approx([5.25, 0.0, -1.0, 3.5], abs=1e-4)  # edges y = +-5.25
    # strips alone: exact inside one lane, a lower bound on a lane boundary
    assert signed_distance(smap.lanes, pts).tolist() == pytest.approx([1.75, 0.0, -1.0, 0.0], abs=1e-4)
    on = constant_velocity(sc)
    assert float(DrivableArea()(on, sc)) == pytest.approx(0.0, abs=1e-9)
    off = constant_velocity(scene([(0, 7.0)], [10.0]))  # 1.75 m past the road edge
    e = float(DrivableArea()(off, sc))
    r = math.sqrt(1.8 ** 2 + 1.5 ** 2) / 2 - 0.2
    assert e == pytest.approx(r + 1.75, rel=1e-4)
    fd_check(lambda t: DrivableArea(heading_grad=True)(t, sc), constant_velocity(scene([(0, 4.8)], [10.0]), lateral=[0.5]))


def test_project_signed_offset_and_extension():
    smap = straight_map()
    dist, lat = project(smap.ego_lane, torch.tensor([[50.0, 2.0], [250.0, -1.0]], dtype=torch.float64), extend=True)
    assert lat[:, 0].tolist() == pytest.approx([2.0, -1.0])  # left positive; runs on straight past the end
    assert dist[:, 0].tolist() == pytest.approx([2.0, 1.0], abs=1e-6)


def test_collision_value_and_gradient():
    sc = scene([(0, 0), (30, 0)], [10.0, 10.0])
    e = CollisionAvoidance(margin=1.0)
    assert float(e(constant_velocity(sc), sc)) == 0.0  # 30 m apart all the way
    close = scene([(0, 0), (6.3, 0.7)], [12.0, 10.0])
    traj = constant_velocity(close, lateral=[0.37, -0.61])
    assert float(e(traj, close)) > 0.0
    fd_check(lambda t: CollisionAvoidance(margin=1.0, heading_grad=True)(t, close), traj)


def test_collision_for_the_adversary_spares_the_ego():
    """agent=1 keeps the adversary clear of bystanders (row 2) but not of the ego it targets (row 0)."""
    at_ego = scene([(0, 0), (6.3, 0.7), (60, 0)], [12.0, 10.0, 10.0])
    e = CollisionAvoidance(margin=1.0, agent=1)
    assert e.rows == (1,)
    assert float(e(constant_velocity(at_ego), at_ego)) == 0.0
    at_bystander = scene([(0, 0), (40, 0), (46.3, 0.7)], [12.0, 12.0, 10.0])
    traj = constant_velocity(at_bystander, lateral=[0.0, 0.37, -0.61])
    assert float(e(traj, at_bystander)) > 0.0
    fd_check(lambda t: CollisionAvoidance(margin=1.0, agent=1, heading_grad=True)(t, at_bystander), traj)


def test_combined_switches_by_d_comb_in_either_order():
    far = scene([(0, 0), (40, 0)], [25.0, 20.0])
    near = scene([(0, 0), (10, 0)], [25.0, 20.0])
    seq = combined(1, "brake_then_cut_in", d_comb=15.0)
    seq.update(far)
    assert isinstance(seq.stages[seq.stage], Braking)
    seq.update(near)
    seq.update(far)  # one-way
    assert isinstance(seq.stages[seq.stage], LaneChange)
    seq2 = combined(1, "cut_in_then_brake", d_comb=0.5)
    beside = scene([(0, 0), (10, 3.5)], [25.0, 20.0])
    seq2.update(beside)
    assert isinstance(seq2.stages[seq2.stage], LaneChange)
    seq2.update(near)
    assert isinstance(seq2.stages[seq2.stage], Braking)
    traj = constant_velocity(near, lateral=[0.0, 0.3])
    fd_check(lambda t: seq2(t, near), traj)
    with pytest.raises(ValueError):
        combined(1, "sideways")


def test_weighted_sum_and_rows():
    sc = scene([(0, 0), (8, 3.5)], [10.0, 10.0])
    traj = constant_velocity(sc)
    w = Weighted([(2.0, TargetSpeed(5.0, 8.0)), (0.5, LaneChange(1, always=True))])
    assert w.rows == (0, 1)
    assert float(w(traj, sc)) == pytest.approx(2.0 * 4.0 + 0.5 * 3.5 ** 2, rel=1e-4)
    with pytest.raises(ValueError):
        Sequence([TargetSpeed(1, 2)], [lambda s: True])
