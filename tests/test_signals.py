"""Traffic lights in the observation, in recorded logs, in the IDM ego and in the red-light metric (real SUMO)."""
from __future__ import annotations

import numpy as np
import pytest

from networks.lanemap import LaneMap
from networks.presets import resolve_network
from networks.signals import GREEN, RED, UNKNOWN, YELLOW, signal_codes
from scenarios.scene_config import SceneConfig
from scenarios.closed_loop import RunSetup, run
from scenarios.scene import SceneWorld
from sumo_bridge.history import AgentHistory
from sumo_bridge.observation import ObservationBuilder
from sumo_bridge.runlog import RunLog
from sumo_bridge.session import SessionConfig, SumoSession
from sumo_bridge.states import VehicleStates


def test_sumo_letters_map_to_four_states():
    np.testing.assert_array_equal(signal_codes("GgyYurRsoO"), [GREEN, GREEN, YELLOW, YELLOW, RED, RED, RED, RED,
                                                               UNKNOWN, UNKNOWN])


def test_signalised_connections_of_converted_and_generated_maps():
    for name, lights in (("urban-grid", 8), ("nuplan-intersection", 1)):
        lm = LaneMap.from_net(resolve_network(name))
        sig = lm.signals
        assert len(sig.lights) == lights and len(sig) > 0
        assert lm.is_internal[sig.lane].all() and not lm.is_internal[sig.approach].any()
        for via, approach in zip(sig.lane, sig.approach):  # the via lane leaves the approach lane
            assert via in lm.successors[approach]
    assert len(LaneMap.from_net(resolve_network("highway-3lane")).signals) == 0


def _ego_before_light(lm: LaneMap, tls: str):
    """An ego 15 m before the stop line of one of `tls`'s connections."""
    k = lm.signals.tls.index(tls)
    a = int(lm.signals.approach[k])
    xy, heading = lm.to_xy(np.array([a]), np.array([lm.length[a] - 15.0]), np.zeros(1))
    return VehicleStates(["ego"], xy[:, 0], xy[:, 1], heading, np.array([8.0]), np.zeros(1), np.array([5.0]),
                         np.array([2.0])), k


@pytest.mark.slow
def test_a_lanes_light_feature_flips_with_sumos_state():
    net = resolve_network("urban-grid")
    lm = LaneMap.from_net(net)
    ego, k = _ego_before_light(lm, "A2")
    builder = ObservationBuilder(lm)
    history = AgentHistory(0.1, num_signals=len(lm.signals))
    seen = {}
    with SumoSession(SessionConfig(net_path=net)) as ses:
        n = len(ses.api.trafficlight.getRedYellowGreenState("A2"))
        for letter, code in (("r", RED), ("G", GREEN), ("y", YELLOW)):
            ses.api.trafficlight.setRedYellowGreenState("A2", letter * n)
            ses.step()
            history.append(ses.time, ego, ses.read_signals(lm.signals))
            obs = builder.build(history, "ego", np.empty(0, int))
            assert obs.signals[k] == code
            lights = obs.lanes[obs.lane_mask][:, :, 8:12]
            assert (lights.sum(-1) == 1).all()  # one state per point
            seen[code] = (lights.argmax(-1)[:, 0] == code).sum()
    # the light's junction lanes carry its state: a handful of segments each time, the rest unknown
    assert all(seen[c] >= 2 for c in (RED, GREEN, YELLOW))


class _RedEverywhere:
    """A scripted agent: every light red, and the live observation of the ego at one step kept."""

    vehicle_id = None

    def __init__(self, session, builder, route_lanes, keep_step: int):
        self.session, self.builder, self.route, self.keep_step = session, builder, route_lanes, keep_step
        self.events, self.kept = [], None

    def overwrite(self, states):
        pass

    def act(self, k, states, history):
        tl = self.session.api.trafficlight
        for tls in tl.getIDList():
            tl.setRedYellowGreenState(tls, "r" * len(tl.getRedYellowGreenState(tls)))
        if k == self.keep_step:
            self.kept = self.builder.build(history, "ego", self.route, step=k)

    def extras(self, steps):
        return {}


def _red_light_run(tmp_path, planner: str):
    # ego 60 m before the signalised junction A2 of the urban grid (A1 at 49 m from 200 m, blocks of 180 m)
    scn = SceneConfig(network="urban-grid", duration=16.0, seed=1, density=0.0, ego_start=320.0, ego_lane=0)
    box = {}

    def agents(session, scene, context, builder):
        box["agent"] = _RedEverywhere(session, builder, scene.route_lanes, keep_step=60)
        return (box["agent"],)

    res = run(RunSetup(SceneWorld.of(scn), planner, agents=agents, progress=False), tmp_path)
    return res, box["agent"]


@pytest.mark.slow
def test_a_scripted_red_light_stops_the_idm_ego_and_logs_replay_the_live_observation(tmp_path):
    res, agent = _red_light_run(tmp_path, "idm")
    red = res.result["metrics"]["red_light"]
    assert red["evaluated"] and red["violations"] == 0 and red["crossings"] == []
    log = RunLog.load(res.run_dir / "runlog.npz")
    e = log.ego_index
    assert log.speed[-1, e] < 0.5  # stopped at the line
    assert res.result["metrics"]["collisions"] == []
    # the saved log rebuilds the observation the live loop built at that step, lights included
    rebuilt = ObservationBuilder(agent.builder.lanemap, agent.builder.config, agent.builder.ego_params)
    obs = rebuilt.build(AgentHistory.from_runlog(log), "ego", agent.route, step=60)
    live = agent.kept
    for key in ("neighbor_agents_past", "lanes", "route_lanes", "lane_mask", "route_mask", "ego_state", "signals"):
        np.testing.assert_array_equal(getattr(obs, key), getattr(live, key), err_msg=key)
    assert (live.lanes[live.lane_mask][:, 0, 10] == 1).any()  # red lanes in sight


@pytest.mark.slow
def test_the_red_light_metric_catches_an_ego_that_runs_the_light(tmp_path):
    res, _ = _red_light_run(tmp_path, "tests.faulty_planners:RunsRedLights")
    red = res.result["metrics"]["red_light"]
    assert red["violations"] == 1 and red["crossings"][0]["tls"] == "A2" and red["crossings"][0]["state"] == "red"
    assert res.result["metrics"]["score"] > 0  # the score itself (nuPlan's) does not count it


def _ego_link_state(scn: SceneConfig, seconds: float) -> list[tuple[float, int]]:
    """(time since the ego departed, state code of the ego's timed link) at every change over `seconds`."""
    import tempfile
    from pathlib import Path

    from networks.routes import first_route_signal
    from scenarios.scene import insert_ego, prepare_scene, start_session, write_demand

    scene = prepare_scene(scn)
    tls, link = first_route_signal(scene.lanemap, scene.route_edges, scene.ego_edge, scene.ego_lane)
    changes = []
    with tempfile.TemporaryDirectory() as tmp:
        session = start_session(scene, write_demand(scene, Path(tmp) / "routes.rou.xml"))
        try:
            insert_ego(session, scene, external=False)
            t0 = session.time
            while session.time - t0 < seconds:
                code = int(signal_codes(session.api.trafficlight.getRedYellowGreenState(tls))[link])
                if not changes or changes[-1][1] != code:
                    changes.append((round(session.time - t0, 1), code))
                session.step()
        finally:
            session.close()
    return changes


@pytest.mark.slow
def test_ego_green_after_turns_the_egos_light_green_that_long_after_it_departs():
    from networks.routes import first_route_signal

    lm = LaneMap.from_net(resolve_network("nuplan-intersection"))
    straight, right = ["lg14", "lg41"], ["lg14", "lg23"]
    tls, link = first_route_signal(lm, straight, "lg14", 0)
    assert lm.lane_ids[int(lm.signals.lane[lm.signals.link.tolist().index(link)])].startswith(":i1_")
    assert first_route_signal(lm, right, "lg14", 0) is None  # that right turn is an unsignalised link
    base = dict(network="nuplan-intersection", ego_start=80.0, ego_speed=8.0, ego_lane=0, density=0.0,
                route=straight)
    # as programmed the ego's approach is red for the first 45 s of the cycle; re-timed it turns green on time
    assert _ego_link_state(SceneConfig(**base), 8.0) == [(0.0, RED)]
    for after, warmup in ((3.0, 0.0), (6.5, 20.0)):
        changes = _ego_link_state(SceneConfig(**base, ego_green_after=after, warmup=warmup), 10.0)
        assert changes[0][1] == RED and (after, GREEN) in changes, changes


def test_ego_green_after_without_a_light_on_the_route_is_a_warning():
    from scenarios.scene import prepare_scene

    scene = prepare_scene(SceneConfig(network="highway-3lane", ego_green_after=4.0))
    assert scene.ego_light is None and "no traffic light on the ego's route" in scene.warnings[-1]
