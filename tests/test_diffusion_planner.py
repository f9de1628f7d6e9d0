"""The shipped diffusion planners drive in closed loop on real SUMO."""
from __future__ import annotations

import numpy as np
import pytest

from planners.diffusion.planner import shipped_weights
from planners.registry import load_planner
from scenarios.scene_config import SceneConfig
from scenarios.closed_loop import RunSetup, run
from scenarios.scene import SceneWorld
from sumo_bridge.runlog import RunLog

pytestmark = pytest.mark.slow  # SUMO scenes, diffusion sampling or training: -m 'not slow' skips them


@pytest.mark.parametrize("decoder", ["dit", "ssds"])
def test_shipped_weights_load_with_their_model_card(decoder):
    assert shipped_weights(decoder).is_file() and shipped_weights(decoder).with_suffix(".md").is_file()
    planner = load_planner(f"diffusion-{decoder}")
    assert planner.model.cfg.decoder == decoder
    assert planner.observation_config.num_neighbors == 16  # the model's own sizes, restored from the checkpoint


def test_a_diffusion_planner_on_another_checkpoint(tmp_path):
    import shutil

    from networks.errors import UserError
    from planners.registry import is_guidable, planner_checkpoints

    mine = tmp_path / "mine.pt"
    shutil.copy(shipped_weights("ssds"), mine)
    spec = f"diffusion-ssds@{mine}"
    assert is_guidable(spec) and planner_checkpoints(spec) == [mine]
    assert load_planner(spec).model.cfg.decoder == "ssds"
    with pytest.raises(UserError, match="no checkpoint file"):
        load_planner(f"diffusion-dit@{tmp_path / 'missing.pt'}")
    assert not is_guidable("idm@x") and not is_guidable("diffusion-dit2")


@pytest.mark.parametrize("decoder", ["dit", "ssds"])
def test_shipped_planner_drives_10s_on_highway_3lane(tmp_path, decoder):
    res = run(RunSetup(SceneWorld.of(SceneConfig(duration=10.0, seed=7)), f"diffusion-{decoder}", progress=False),
              tmp_path)
    r = res.result
    assert r["planner_faults"] == 0 and r["end_reason"] == "duration"
    assert r["metrics"]["collisions"] == []
    assert r["metrics"]["ego_progress_m"] > 100.0
    log = RunLog.load(res.run_dir / "runlog.npz")
    pred = log.extras["neighbor_pred"]  # neighbour predictions of the joint sample are kept
    assert pred.shape[0] == log.num_steps and pred.shape[2:] == (80, 2) and np.isfinite(pred).any()


def test_keep_lane_guidance_holds_the_ego_on_its_lane(tmp_path):
    """The shipped model drifts right (SUMO's keep-right habit); DPS lane keeping on the ego row corrects it."""
    from pathlib import Path

    import planners.guidance
    from networks.lanemap import LaneMap

    preset = Path(planners.guidance.__file__).parent / "presets" / "keep-lane.toml"
    res = run(RunSetup(SceneWorld.of(SceneConfig(duration=10.0, seed=7)), "diffusion-dit", str(preset),
                       progress=False), tmp_path)
    r = res.result
    assert r["planner_faults"] == 0 and r["metrics"]["collisions"] == []
    assert r["metrics"]["multipliers"]["drivable_area"] == 1.0
    log = RunLog.load(res.run_dir / "runlog.npz")
    e = log.ego_index
    lm = LaneMap.from_net(r["config"]["net_path"])
    xy = np.stack([log.x[:, e], log.y[:, e]], 1)
    lanes = lm.match(xy, log.heading[:, e])
    _, d = lm.frenet(xy, lanes)
    assert len(set(lm.lane_index[lanes].tolist())) == 1  # never left its lane
    assert np.abs(d).max() < 0.6


def test_stitch_starts_a_row_where_the_vehicle_goes_and_keeps_its_far_part():
    from planners.diffusion.stitch import stitch

    T, dt, v = 80, 0.1, 20.0
    t = dt * np.arange(1, T + 1)
    row = np.stack([v * t + 1.2, np.full(T, -0.6), np.ones(T), np.zeros(T)], 1)  # 1.2 m ahead, 0.6 m right
    current = np.array([0.0, 0.0, 1.0, 0.0, v, 0.0])
    out = stitch(row, current, dt, fade_s=1.0)
    assert np.allclose(out[0, :2], [v * dt, 0.0])
    assert np.allclose(out[10:, :2], row[10:, :2])  # untouched from fade_s on
    assert np.all(np.diff(out[:, 0]) > 0) and np.allclose(out[:, 2] ** 2 + out[:, 3] ** 2, 1.0)


def test_a_row_that_brakes_harder_than_the_stitch_does_not_turn_the_vehicle_round():
    """A guided row told to give way stops at once from 7.7 m/s, its second waypoint 0.2 m behind the first (the
    crossing adversary at the nuPlan intersection); the stitch starts it 0.77 m ahead. Read as directions, the
    backward step flipped the heading by pi, the tracker steered to full lock and the vehicle spun (-1.7 rad/s).
    Now a backward step keeps the heading, and the tracked vehicle brakes in a straight line."""
    from planners.diffusion.planner import row_trajectory
    from planners.diffusion.stitch import stitch
    from sumo_bridge.controlled import ControlledVehicle, centers_to_rear_axle
    from sumo_bridge.kinematics import BicycleState
    from sumo_bridge.vehicle import VehicleParams

    T, dt, v = 80, 0.1, 7.7
    t = dt * np.arange(1, T + 1)
    x = np.where(t < 0.15, 0.05, -0.15 + 0.6 * (t - 0.2))  # still at once, a step 0.2 m back, then creeping on
    row = np.stack([x, np.zeros(T), np.ones(T), np.zeros(T)], 1)
    current = np.array([0.0, 0.0, 1.0, 0.0, v, 0.0])
    out = stitch(row, current, dt)
    assert (np.diff(np.concatenate([[0.0], out[:, 0]])) < -0.05).any()  # the shift does make it step back
    assert out[:, 2].min() > 0.9  # ... and the headings still point forward (cos > 0.9)
    params = VehicleParams()
    plan = centers_to_rear_axle(row_trajectory(out).to_world(0.0, 0.0, 0.0), params)
    car = ControlledVehicle(None, BicycleState(-params.center_offset, 0.0, 0.0, v), dt, params)
    headings = [car.advance(plan, 0.0).heading for _ in range(15)]
    assert max(abs(h) for h in headings) < 1e-9  # straight on; before this rule it turned by 0.13 rad
    # rows that move forward keep the vectorised headings: the same numbers as before this rule
    fwd = np.stack([v * t, 0.3 * np.sin(t), np.ones(T), np.zeros(T)], 1)
    d = np.diff(np.vstack([current[None, :2], stitch(fwd, current, dt)[:, :2]]), axis=0)
    np.testing.assert_array_equal(np.arctan2(stitch(fwd, current, dt)[:, 3], stitch(fwd, current, dt)[:, 2]),
                                  np.arctan2(np.sin(np.arctan2(d[:, 1], d[:, 0])), np.cos(np.arctan2(d[:, 1], d[:, 0]))))


def test_diffusion_ego_plan_starts_at_the_current_speed():
    """The raw ego row's first waypoint is often a metre off (see stitch.py); the plan the tracker gets is not."""
    planner = load_planner("diffusion-dit")
    raw_row = np.stack([np.linspace(3.0, 160.0, 80), np.linspace(0.8, 0.0, 80), np.ones(80), np.zeros(80)], 1)

    class Obs:
        ego_state = np.array([12.0, 0.0, 0.0, 0.0])

    plan = planner.ego_trajectory(raw_row, Obs())
    assert abs(plan.x[1] - 1.2) < 1e-9 and abs(plan.y[1]) < 1e-9 and plan.x[0] == 0.0
    planner.stitch_s = 0.0
    assert abs(planner.ego_trajectory(raw_row, Obs()).x[1] - 3.0) < 1e-9  # stitch_s = 0 keeps the sample
