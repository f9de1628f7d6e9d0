"""The shipped diffusion planners drive in closed loop on real SUMO."""
from __future__ import annotations

import numpy as np
import pytest

from planners.diffusion.planner import shipped_weights
from planners.registry import load_planner
from scenarios.nominal import NominalScenario
from scenarios.runner import run_nominal
from sumo_bridge.runlog import RunLog


@pytest.mark.parametrize("decoder", ["dit", "ssds"])
def test_shipped_weights_load_with_their_model_card(decoder):
    assert shipped_weights(decoder).is_file() and shipped_weights(decoder).with_suffix(".md").is_file()
    planner = load_planner(f"diffusion-{decoder}")
    assert planner.model.cfg.decoder == decoder
    assert planner.observation_config.num_neighbors == 16  # the model's own sizes, restored from the checkpoint


@pytest.mark.parametrize("decoder", ["dit", "ssds"])
def test_shipped_planner_drives_10s_on_highway_3lane(tmp_path, decoder):
    res = run_nominal(NominalScenario(duration=10.0, seed=7), planner=f"diffusion-{decoder}", out=tmp_path,
                      progress=False)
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
    res = run_nominal(NominalScenario(duration=10.0, seed=7), planner="diffusion-dit", out=tmp_path, progress=False,
                      guidance=str(preset))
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
