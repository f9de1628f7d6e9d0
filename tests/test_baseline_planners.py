"""The floor and the strong baseline: `cruise` (straight ahead at constant speed) and `pdm-closed` (IDM proposals
simulated and scored with the bench's own metrics), in real SUMO scenes."""
from __future__ import annotations

import numpy as np
import pytest

from planners.pdm_closed import PDMClosedPlanner
from planners.registry import load_planner
from scenarios.closed_loop import RunSetup, run
from scenarios.metrics import comfort, drivable_area_compliance, no_at_fault_collisions, ttc_within_bound
from scenarios.scene import SceneWorld
from scenarios.scene_config import SceneConfig
from sumo_bridge.controlled import shift_plan
from sumo_bridge.kinematics import BicycleState, bicycle_step, bicycle_step_many
from sumo_bridge.runlog import ROLE_BACKGROUND, ROLE_EGO, RunLog
from sumo_bridge.tracker import BatchTracking, LQRTracker
from sumo_bridge.trajectory import Trajectory
from sumo_bridge.vehicle import VehicleParams, rear_axle_to_center

STOPPED_LEAD = """<routes>
  <vType id="car" length="4.5" width="1.8"/>
  <vehicle id="stopped" type="car" depart="0" departLane="1" departPos="stop" departSpeed="0"
           insertionChecks="none">
    <route edges="main.0 main.1 main.2"/>
    <stop lane="main.0_1" endPos="425" duration="1000"/>
  </vehicle>
</routes>
"""


def _run(tmp_path, planner, **scene):
    res = run(RunSetup(SceneWorld.of(SceneConfig(seed=1, **scene)), planner, progress=False), tmp_path / planner)
    return res.result, res.log


@pytest.fixture(scope="module")
def stopped_lead(tmp_path_factory):
    path = tmp_path_factory.mktemp("scene") / "stopped.rou.xml"
    path.write_text(STOPPED_LEAD)
    return str(path)


def test_both_are_built_in_planners():
    assert type(load_planner("cruise")).__name__ == "CruisePlanner"
    assert isinstance(load_planner("pdm-closed"), PDMClosedPlanner)


def test_batch_tracking_is_the_scalar_tracker_step_for_step():
    """pdm-closed simulates its proposals with BatchTracking + bicycle_step_many: the ego's own LQR tracker and
    bicycle model (LQRTracker.control, bicycle_step), all proposals at once. Bends, stops, offsets, as the
    closed loop shifts a plan by its age every step."""
    p, dt = VehicleParams(), 0.1
    tracker, batch = LQRTracker(p, dt), BatchTracking(LQRTracker(p, dt))
    rng = np.random.default_rng(0)
    t = np.arange(81) * dt
    refs, states = [], []
    for radius in (25.0, -60.0, 1e9, 90.0, -1e9, 40.0):
        v = np.maximum(rng.uniform(0.0, 25.0) + rng.uniform(-3.0, 1.5) * t, 0.0)
        s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)])
        h = s / radius
        x, y = (radius * np.sin(h), radius * (1.0 - np.cos(h))) if abs(radius) < 1e8 else (s, np.zeros_like(s))
        refs.append(Trajectory(t, x, y + rng.uniform(-1, 1) * (1 - np.exp(-t / 1.5)), h, "world", v))
        states.append(BicycleState(*rng.uniform(-1, 1, 2), rng.uniform(-0.1, 0.1), rng.uniform(0, 25),
                                   rng.uniform(-0.05, 0.05)))
    arr = np.array([[s.x, s.y, s.heading, s.speed, s.steer] for s in states])
    for k in range(40):
        age, keep = k * dt, t >= k * dt - 1e-9
        cmd = []
        for i, ref in enumerate(refs):
            cmd.append(tracker.control(states[i], shift_plan(ref, age)))
            states[i] = bicycle_step(states[i], *cmd[-1], dt, p)
        a, r = batch.control(*arr.T, t[keep] - age, *(np.stack([getattr(ref, f)[keep] for ref in refs])
                                                        for f in ("x", "y", "heading", "speed")))
        arr = np.stack(bicycle_step_many(*arr.T, a, r, dt, p), 1)
        np.testing.assert_allclose(np.stack([a, r], 1), cmd, atol=1e-9)
        np.testing.assert_allclose(arr, [[s.x, s.y, s.heading, s.speed, s.steer] for s in states], atol=1e-9)


@pytest.mark.slow  # a SUMO scene
def test_cruise_leaves_the_road_on_a_curve(tmp_path):
    result, _ = _run(tmp_path, "cruise", network="highway-curved", duration=10.0, density=5.0)
    assert result["metrics"]["multipliers"]["drivable_area"] == 0.0
    assert result["metrics"]["score"] == 0.0


@pytest.mark.slow  # a SUMO scene
def test_cruise_rear_ends_a_stopped_lead_that_pdm_closed_stops_behind(tmp_path, stopped_lead):
    scene = dict(duration=13.0, routes=stopped_lead, ego_start=300.0, ego_lane=1, ego_speed=15.0)
    cruise, _ = _run(tmp_path, "cruise", **scene)
    assert [c["track_id"] for c in cruise["metrics"]["at_fault_collisions"]] == ["stopped"]
    assert cruise["metrics"]["score"] == 0.0
    pdm, log = _run(tmp_path, "pdm-closed", **scene)
    m = pdm["metrics"]
    assert m["collisions"] == [] and m["multipliers"]["no_at_fault_collisions"] == 1.0
    e, j = log.ego_index, list(log.agent_ids).index("stopped")
    gap = np.hypot(log.x[-1, j] - log.x[-1, e], log.y[-1, j] - log.y[-1, e]) - 0.5 * (log.length[e] + log.length[j])
    assert log.speed[-1, e] < 0.3 and 0.5 < gap < 8.0  # stopped behind it, at IDM's minimum gap or so
    assert pdm["planner_faults"] == 0


def _lane_at_end(log: RunLog, network: str) -> str:
    from networks.lanemap import LaneMap
    from networks.presets import build_preset

    lm, e = LaneMap.from_net(build_preset(network)), log.ego_index
    return lm.lane_ids[int(lm.match(np.array([[log.x[-1, e], log.y[-1, e]]]), np.array([log.heading[-1, e]]))[0])]


@pytest.mark.slow  # a SUMO scene
def test_pdm_closed_changes_lanes_to_its_exit_where_idm_keeps_its_lane(tmp_path):
    """A route onto the off-ramp from the left lane of three, 400 m before it: the centreline changes lanes
    along the route (three changes), on the road, without a collision, scoring at least what IDM does."""
    scene = dict(network="highway-offramp", route=["main.0", "main.1", "main.2", "offramp"], ego_start=1150.0,
                 ego_lane=2, duration=17.0, density=8.0)
    pdm, log = _run(tmp_path, "pdm-closed", **scene)
    m = pdm["metrics"]
    assert m["collisions"] == [] and all(v == 1.0 for v in m["multipliers"].values()), m["multipliers"]
    assert _lane_at_end(log, "highway-offramp") in ("main.2_0", ":m3_0_0", "offramp_0")  # the exit lane
    assert pdm["planner_faults"] == 0
    idm, idm_log = _run(tmp_path, "idm", **scene)
    assert _lane_at_end(idm_log, "highway-offramp") == "main.2_3"  # kept its lane, past the exit
    assert m["score"] >= idm["metrics"]["score"] - 1e-9


CAPTURED: dict = {}


class CapturingPDM(PDMClosedPlanner):
    """pdm-closed keeping its proposals and scores of the first plan at or after 4 s."""

    def plan(self, obs):
        traj = super().plan(obs)
        if obs.time >= 4.0 and "last" not in CAPTURED:
            CAPTURED.update(last=self.last, agents=self._forecast(obs), lanemap=self.lm)
        return traj


@pytest.mark.slow  # a SUMO scene
def test_proposals_and_the_chosen_score_are_what_the_metrics_say(tmp_path, stopped_lead):
    """15 proposals (5 speeds x 3 offsets); the planner's metric values of the chosen one are those the bench's
    metric functions give a run log of its simulated states beside the forecast agents (approaching a stopped car)."""
    CAPTURED.clear()
    result = run(RunSetup(SceneWorld.of(SceneConfig(seed=1, duration=5.5, routes=stopped_lead, ego_start=300.0,
                                                    ego_speed=15.0)), "tests.test_baseline_planners:CapturingPDM",
                          progress=False), tmp_path)
    assert result.result["planner_faults"] == 0
    last, agents, lm = CAPTURED["last"], CAPTURED["agents"], CAPTURED["lanemap"]
    assert len(last["scores"]) == 15 and len(set(zip(last["targets"], last["offsets"]))) == 15
    best = last["best"]
    assert last["scores"][best] == max(last["scores"]) and last["scores"][best] > 0.5
    st = {k: v[best] for k, v in last["states"].items()}
    K, N = len(st["x"]), len(agents["speed"])
    t = np.arange(K) * 0.1
    params = VehicleParams()
    cx, cy = rear_axle_to_center(st["x"], st["y"], st["heading"], params)
    ax = agents["xy"][:, 0][None] + (agents["speed"] * np.cos(agents["heading"]))[None] * t[:, None]
    ay = agents["xy"][:, 1][None] + (agents["speed"] * np.sin(agents["heading"]))[None] * t[:, None]
    log = RunLog(dt=0.1, t=t, agent_ids=np.array(["ego"] + [f"a{j}" for j in range(N)]),
                 role=np.array([ROLE_EGO] + [ROLE_BACKGROUND] * N, np.int8),
                 length=np.r_[params.length, agents["length"]], width=np.r_[params.width, agents["width"]],
                 x=np.column_stack([cx, ax]), y=np.column_stack([cy, ay]),
                 heading=np.column_stack([st["heading"], np.broadcast_to(agents["heading"], (K, N))]),
                 speed=np.column_stack([st["speed"], np.broadcast_to(agents["speed"], (K, N))]),
                 accel=np.column_stack([st["accel"], np.zeros((K, N))]), ego_plan=np.full((K, 2, 3), np.nan),
                 ego_steer=np.zeros(K))
    assert last["multipliers"]["no_at_fault_collisions"][best] == no_at_fault_collisions(log, lm).value
    assert last["multipliers"]["drivable_area"][best] == drivable_area_compliance(log, lm).value
    assert last["weighted"]["ttc"][best] == ttc_within_bound(log, lm).value
    assert last["weighted"]["comfort"][best] == comfort(log).value
    slower = [i for i in range(15) if last["weighted"]["comfort"][i] == 0.0]
    assert all(comfort(_with_states(log, last, i)).value == 0.0 for i in slower[:2])


def _with_states(log: RunLog, last: dict, i: int) -> RunLog:
    """`log` with the ego's states those of proposal i."""
    from dataclasses import replace

    st = {k: v[i] for k, v in last["states"].items()}
    cx, cy = rear_axle_to_center(st["x"], st["y"], st["heading"], VehicleParams())
    cols = {k: getattr(log, k).copy() for k in ("x", "y", "heading", "speed", "accel")}
    for k, v in (("x", cx), ("y", cy), ("heading", st["heading"]), ("speed", st["speed"]), ("accel", st["accel"])):
        cols[k][:, 0] = v
    return replace(log, **cols)
