"""Ego defence: the defence energies, the presets by name, the denoiser-call count of every preset, and in
closed loop a guided ego that brakes earlier than the unguided one in a scripted cut-in (same seed)."""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch

from networks.errors import UserError
from planners.diffusion import solver
from planners.guidance.composition import Weighted
from planners.guidance.config import load_guidance
from planners.guidance.dapse import PRESETS, DAPSEConfig, DAPSETrace, dapse_sample, model_calls
from planners.guidance.dps import PRESETS as DPS_PRESETS
from planners.guidance.dps import DPSConfig, dps_sample, guidance_step, schedule
from planners.guidance.energies import CollisionAvoidance, HeadwayGuard, LaneChange, SpeedBand, TargetSpeed, TTCGuard
from planners.guidance.energies.base import along_path
from planners.guidance.named import guidance_path, preset_names
from planners.diffusion.normalise import traj_from_model, traj_to_model

from .guidance_helpers import constant_velocity, scene

torch.set_num_threads(1)

# what docs/guidance.md#presets states: denoiser calls of one plan after the encoder
DOCUMENTED_CALLS = {"dapse/paper": 12, "dapse/default": 19, "dapse/fast": 6, "dapse/accurate": 43,
                    "dps/replan": 9, "dps/exact": 21, "dps/single": 21, "unguided": 11}


def _counting(calls: list):
    def denoise(x, t):
        calls.append(t)
        return 0.9 * x
    return denoise


def test_every_preset_makes_the_documented_number_of_model_calls():
    sc = scene([(0, 0), (30, 0)], [20.0, 15.0])
    energy = TargetSpeed(5.0, 8.0)  # cheap: the count, not the energy, is under test
    x_T = 0.5 * torch.randn(1, 2, 80, 4, generator=torch.Generator().manual_seed(0))
    counted = {}
    for name, over in PRESETS.items():
        calls, trace = [], DAPSETrace()
        cfg = DAPSEConfig(**over)
        dapse_sample(_counting(calls), x_T, lambda x: energy(traj_from_model(x), sc), cfg,
                     mask=torch.tensor([1.0, 0.0])[None, :, None, None], generator=torch.Generator().manual_seed(1),
                     trace=trace)
        assert len(calls) == trace.model_calls == model_calls(cfg)
        counted[f"dapse/{name}"] = len(calls)
    for name, over in DPS_PRESETS.items():
        calls = []
        cfg = DPSConfig(**over)
        dps_sample(_counting(calls), x_T, energy, sc, cfg)
        assert len(calls) == solver.model_calls(len(schedule(cfg)) - 1)
        counted[f"dps/{name}"] = len(calls)
    calls = []
    solver.sample(_counting(calls), x_T, solver.time_steps(10))
    counted["unguided"] = len(calls)
    assert counted == DOCUMENTED_CALLS


def test_headway_guard_sees_a_cut_in_coming_and_answers_by_braking():
    # ego at 25 m/s; a car 12 m ahead in the next lane (3.5 m left) at 22 m/s
    calm = scene([(0, 0), (12, 3.5)], [25.0, 22.0])
    traj = constant_velocity(calm)
    assert float(HeadwayGuard()(traj, calm)) < 1e-3  # beside, not in front: no threat
    cut = scene([(0, 0), (12, 3.5)], [25.0, 22.0])
    cut.velocity[1, 1] = -1.5  # ... drifting towards the ego lane: its observed velocity says it is coming in
    e = HeadwayGuard()
    assert float(e(traj, cut)) > 1.0  # the model's rows still go straight; the observed velocity is the warning
    assert float(HeadwayGuard(cv_s=0.0)(traj, cut)) < 1e-3
    # (no finite-difference check: the frame and the in-front indicator are held fixed by design)
    out = traj_from_model(guidance_step(traj_to_model(traj), e, cut, (0,), 0.3))
    v_before = torch.diff(traj[0, 0, :, 0]) / 0.1
    v_after = torch.diff(out[0, 0, :, 0]) / 0.1
    assert float(e(out, cut)) < float(e(traj, cut))
    assert (v_after[:20] < v_before[:20] - 0.05).all()  # slower from the first second on: braking now
    assert torch.allclose(out[0, 0, :, 1], traj[0, 0, :, 1], atol=1e-9)  # not a swerve
    assert torch.allclose(out[0, 1], traj[0, 1], atol=1e-9)  # the neighbour's row is the scene, not moved


def test_along_path_keeps_only_the_tangential_gradient():
    sc = scene([(0, 0), (10, 1.0)], [20.0, 10.0])
    traj = constant_velocity(sc).requires_grad_(True)
    e = CollisionAvoidance(margin=3.0, agent=0)
    (g_free,) = torch.autograd.grad(e(traj, sc).sum(), traj)
    (g_along,) = torch.autograd.grad(e(along_path(traj, sc, [0]), sc).sum(), traj)
    assert g_free[0, 0, :, 1].abs().max() > 1e-3 and g_along[0, 0, :, 1].abs().max() < 1e-9
    assert torch.allclose(g_along[0, 0, :, 0], g_free[0, 0, :, 0])  # heading along +x: x is the tangent
    assert CollisionAvoidance(lateral=False).order == 1 and CollisionAvoidance().order == 0


def test_a_braking_step_on_a_curve_stays_on_the_path():
    """Velocity steps integrate into chords; a tangential energy's waypoints stay on their own arc."""
    R, T = 150.0, 80
    sc = scene([(0, 0), (0, 0)], [25.0, 18.0])
    s_ego = 25.0 * 0.1 * torch.arange(1, T + 1, dtype=torch.float64)
    s_nb = 15.0 + 18.0 * 0.1 * torch.arange(1, T + 1, dtype=torch.float64)
    arc = lambda s: torch.stack([R * torch.sin(s / R), R - R * torch.cos(s / R)], -1)  # noqa: E731
    sc.current[1, :2] = arc(torch.tensor([15.0], dtype=torch.float64))[0]
    h = lambda s: torch.stack([torch.cos(s / R), torch.sin(s / R)], -1)  # noqa: E731
    traj = torch.cat([torch.stack([arc(s_ego), arc(s_nb)])[None], torch.stack([h(s_ego), h(s_nb)])[None]], -1)
    e = HeadwayGuard(cv_s=0.0)
    out = traj_from_model(guidance_step(traj_to_model(traj), e, sc, (0,), 0.3, inner=3, max_step=4.0))
    assert float(e(out, sc)) < float(e(traj, sc))
    moved = (out[0, 0, :, :2] - traj[0, 0, :, :2]).norm(dim=-1)
    off_arc = ((out[0, 0, :, :2] - torch.tensor([0.0, R], dtype=torch.float64)).norm(dim=-1) - R).abs()
    assert moved.max() > 3.0 and off_arc.max() < 0.1  # metres back along the arc, centimetres off it


def test_mixed_orders_step_each_group_in_its_own_order():
    """Lane keeping (positions) with a speed band (velocities): stepped together in velocities, the lane
    residual integrates into a lateral overshoot; per group, both energies go down."""
    sc = scene([(0, 0)], [20.0])
    traj = constant_velocity(sc, lateral=[1.5])
    lane, band = LaneChange(0, always=True), SpeedBand(factor=0.8, half=1.0, margin=0.0)
    band.update(sc)
    both = Weighted([(1.0, lane), (1.0, band)])
    assert [k for k, _ in both.by_order()] == [(0, False), (1, False)]
    out = traj_from_model(guidance_step(traj_to_model(traj), both, sc, (0,), 0.3))
    for e in (lane, band):
        assert float(e(out, sc)) < float(e(traj, sc))
    assert out[0, 0, :, 1].abs().max() < 1.6  # no overshoot past the 1.5 m it started from


def test_speed_band_latches_v0_and_ttc_guard_bounds():
    band = SpeedBand(factor=0.8, half=1.0)
    band.update(scene([(0, 0)], [25.0]))
    band.update(scene([(0, 0)], [10.0]))  # later plans do not move the band
    assert band.band == pytest.approx((19.0, 21.0))
    band.reset()
    band.update(scene([(0, 0)], [10.0]))
    assert band.band == pytest.approx((7.0, 9.0))
    with pytest.raises(ValueError):
        TTCGuard(lt=0.0)
    sc = scene([(0, 0), (20, 0)], [25.0, 15.0])  # closing at 10 m/s on the lead: a threat within lt
    assert float(TTCGuard(lt=4.0)(constant_velocity(sc), sc)) > float(TTCGuard(lt=0.5)(constant_velocity(sc), sc))


def test_presets_by_name_and_bad_names():
    assert {"defend", "speed-band", "keep-lane"} <= set(preset_names())
    assert guidance_path("defend").name == "defend.toml"
    spec = load_guidance("defend")
    assert spec.sampler == "dps" and set(spec.energy.rows) == {0}  # the ego's row only
    with pytest.raises(UserError, match="guidance file defnd does not exist and is not a preset name; presets: .*defend"):
        guidance_path("defnd")
    with pytest.raises(UserError, match="lateral = 'no'.*wrong type"):
        from planners.guidance.config import parse_guidance
        parse_guidance({"guidance": {"sampler": "dps", "energy": [{"type": "collision", "lateral": "no"}]}})


class CutIn:
    """A background car 11 m ahead in the next lane, taken over on the first step: it cuts into the ego's lane
    over 2.5 s from t = 0.5 s while braking at 2.5 m/s^2 (down by 8 m/s) - the same script for both egos."""

    def __init__(self, session, lanemap, vid: str):
        self.session, self.lanemap, self.target = session, lanemap, vid
        self.vehicle_id, self.events, self.car = None, [], None

    def overwrite(self, states) -> None:
        if self.car is not None:
            self.car.write_into(states)

    def act(self, k, states, history) -> None:
        from scenarios.scene import EGO_ID
        from sumo_bridge.controlled import ControlledVehicle, params_for_size
        from sumo_bridge.external import ExternalVehicle
        from sumo_bridge.trajectory import Trajectory

        if self.car is None:
            api, r, e = self.session.api, states.row(self.target), states.row(EGO_ID)
            api.route.add("cut-in", list(api.vehicle.getRoute(self.target)))
            ext = ExternalVehicle(api, self.target, "cut-in", api.vehicle.getTypeID(self.target),
                                  params_for_size(float(states.length[r]), float(states.width[r])), self.lanemap)
            ext.detach(self.target)
            self.car = ControlledVehicle.take_over(ext, states, 0.1)
            st, v0 = self.car.state, float(states.speed[r])
            c, s = np.cos(st.heading), np.sin(st.heading)
            T = np.round(np.arange(0.0, 10.0 + 1e-9, 0.1), 10)
            ramp = np.clip((T - 0.5) / 2.5, 0, 1)
            lat = (-s * (states.x[e] - st.x) + c * (states.y[e] - st.y)) * (3 * ramp ** 2 - 2 * ramp ** 3)
            v = np.maximum(v0 - 2.5 * np.clip(T - 0.5, 0, None), v0 - 8)
            lon = np.concatenate([[0.0], np.cumsum(v[1:] * 0.1)])
            x, y = st.x + c * lon - s * lat, st.y + s * lon + c * lat
            heading = np.unwrap(np.arctan2(np.gradient(y), np.gradient(x)))  # a car turns into the lane, no crab
            self.script = Trajectory(T, x, y, heading, "world")
            self.start, self.vehicle_id = k, self.target
        self.car.follow(self.script, (k - self.start) * 0.1)

    def extras(self, steps: int) -> dict:
        return {}


def _cut_in_run(guidance: str | None) -> np.ndarray:
    from scenarios.scene_config import SceneConfig
    from scenarios.closed_loop import RunSetup, run
    from scenarios.scene import SceneWorld
    from sumo_bridge.runlog import RunLog

    def agents(session, scene, context, builder):
        states = session.read_states()
        from scenarios.scene import EGO_ID
        e = states.row(EGO_ID)
        c, s = np.cos(states.heading[e]), np.sin(states.heading[e])
        lon = c * (states.x - states.x[e]) + s * (states.y - states.y[e])
        lat = -s * (states.x - states.x[e]) + c * (states.y - states.y[e])
        ahead = [i for i in range(len(states)) if i != e and 5 < lon[i] < 20 and 2.5 < abs(lat[i]) < 4.5]
        assert ahead, "the scene needs a car just ahead in the next lane"
        return (CutIn(session, scene.lanemap, states.ids[min(ahead, key=lambda i: lon[i])]),)

    with tempfile.TemporaryDirectory() as tmp:
        out = run(RunSetup(SceneWorld.of(SceneConfig(duration=3.5, density=12.0, ego_start=400.0, seed=3)),
                           "diffusion-dit", guidance, agents, progress=False), tmp)
        log = RunLog.load(Path(out.run_dir) / "runlog.npz")
    return log.speed[:, log.ego_index]


@pytest.mark.slow
def test_a_defending_ego_brakes_earlier_in_a_scripted_cut_in():
    free, guided = _cut_in_run(None), _cut_in_run("defend")
    decel = lambda v: np.flatnonzero((v[5:] - v[:-5]) / 0.5 < -0.5)  # noqa: E731 - 0.5 s differences
    first_free, first_guided = decel(free), decel(guided)
    assert first_guided.size, "the defending ego never braked"
    assert not first_free.size or first_guided[0] <= first_free[0]
    assert guided[-1] < free[-1] - 1.0  # and it is slower when the cut-in car is in its lane
    # (the gated ego sees the threat in its unguided sample within 0.5 s of the cut-in's start and brakes 24 -> 15
    # m/s clear of it; with dit-v3 the unguided ego did not brake and drove into the car at t = 3.0 s, with dit-v4
    # it starts braking at the same step as the guided one, to 22.4 m/s)
