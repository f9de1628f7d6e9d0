"""The closed loop end to end on real SUMO: IDM ego among background traffic, run directory, faults."""
from __future__ import annotations

import json

import numpy as np
import pytest
import sumolib

from scenarios.scene_config import SceneConfig
from scenarios.closed_loop import RunSetup, run
from scenarios.scene import SceneWorld
from sumo_bridge.runlog import ROLE_EGO, RunLog

pytestmark = pytest.mark.slow  # SUMO scenes, diffusion sampling or training: -m 'not slow' skips them


@pytest.fixture(scope="module")
def idm_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    return run(RunSetup(SceneWorld.of(SceneConfig(duration=30.0, seed=3)), "idm", progress=False), out)


def test_idm_ego_30s_without_collision_and_with_progress(idm_run):
    res = idm_run.result
    assert res["end_reason"] == "duration"
    assert res["duration_s"] >= 29.8
    assert res["num_vehicles"] >= 40
    m = res["metrics"]
    assert m["collisions"] == [] and m["multipliers"]["no_at_fault_collisions"] == 1.0
    assert m["weighted"]["progress"] > 0.8
    assert res["planner_faults"] == 0
    assert m["score"] > 0.8


def test_run_directory_contents(idm_run):
    run = idm_run.run_dir
    result = json.loads((run / "result.json").read_text())
    assert result["schema_version"] == 1 and result["config"]["planner"] == "idm"
    assert "eclipse-sumo" in result["versions"]
    log = RunLog.load(run / "runlog.npz")
    e = log.ego_index
    assert log.role[e] == ROLE_EGO and np.isfinite(log.x[:, e]).all()
    assert np.isfinite(log.ego_plan[5]).all()  # plans recorded in the world frame
    # the run log's plan layout: box centres from t = 0, so row 0 is the ego's own pose (was the rear axle)
    np.testing.assert_allclose(log.ego_plan[5, 0], [log.x[5, e], log.y[5, e], log.heading[5, e]], atol=1e-6)
    # the FCD output parses with sumolib and holds every vehicle of the run
    fcd_ids = {v.id for step in sumolib.xml.parse(str(run / "fcd.xml"), "timestep") for v in (step.vehicle or [])}
    assert set(log.agent_ids) <= fcd_ids


def test_background_reacts_to_the_ego(tmp_path):
    """A slow external ego makes its SUMO follower slow down (SUMO's traffic reacts to it)."""
    res = run(RunSetup(SceneWorld.of(SceneConfig(duration=12.0, seed=5, ego_speed=25.0)),
                       "tests.faulty_planners:Crawl", progress=False), tmp_path)
    log = RunLog.load(res.run_dir / "runlog.npz")
    e = log.ego_index
    # vehicles behind the ego in its lane end up slower than the lane's free flow
    behind = [i for i in range(len(log.agent_ids)) if i != e and np.isfinite(log.x[-1, i])
              and 0 < log.x[-1, e] - log.x[-1, i] < 60 and abs(log.y[-1, i] - log.y[-1, e]) < 1.5]
    assert behind, "no follower behind the ego"
    assert min(log.speed[-1, i] for i in behind) < 12.0
    assert res.result["metrics"]["collisions"] == []


@pytest.mark.parametrize("planner", ["RaisesSometimes", "ReturnsNaN", "WrongShape"])
def test_faulty_planner_gets_fallback_and_run_goes_on(tmp_path, planner):
    res = run(RunSetup(SceneWorld.of(SceneConfig(duration=5.0, seed=1)), f"tests.faulty_planners:{planner}",
                       progress=False), tmp_path)
    faults = [e for e in res.result["events"] if e["kind"] == "planner_fault"]
    assert faults and res.result["planner_faults"] == len(faults)
    assert res.result["duration_s"] >= 4.8
    assert all(e["error"] for e in faults)


@pytest.mark.parametrize("model", ["eidm", "krauss", "acc", "w99"])
def test_traffic_models_swap_around_the_same_planner(tmp_path, model):
    res = run(RunSetup(SceneWorld.of(SceneConfig(duration=4.0, traffic_model=model, seed=2)), progress=False), tmp_path)
    assert res.result["end_reason"] == "duration" and res.result["num_vehicles"] > 20


def test_sublane_model_and_flow_demand(tmp_path):
    res = run(RunSetup(SceneWorld.of(SceneConfig(duration=4.0, lane_change="sl2015", flow=1200.0, seed=4)),
                       progress=False), tmp_path)
    assert res.result["end_reason"] == "duration" and res.result["metrics"]["collisions"] == []


def test_run_ends_at_the_end_of_the_route(tmp_path):
    res = run(RunSetup(SceneWorld.of(SceneConfig(duration=30.0, ego_start=1e6, density=5.0)), progress=False), tmp_path)
    assert res.result["end_reason"] == "route_end" and res.result["duration_s"] < 5.0
