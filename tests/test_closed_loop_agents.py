"""ClosedLoop with a scripted planner and a scripted second vehicle: one controlled-vehicle path for both."""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest

from scenarios.scene_config import SceneConfig
from scenarios.scene import EGO_ID, insert_ego, prepare_scene, start_session, write_demand
from sumo_bridge.controlled import ControlledVehicle, params_for_size
from sumo_bridge.engine import ClosedLoop, LoopConfig
from sumo_bridge.external import ExternalVehicle
from sumo_bridge.observation import ObservationBuilder
from sumo_bridge.runlog import ROLE_ADVERSARY
from sumo_bridge.trajectory import Trajectory

HORIZON = np.round(np.arange(0.0, 8.0 + 1e-9, 0.1), 10)


class Straight:
    """The scripted planner: straight ahead at the speed it has."""

    def __init__(self):
        self.calls = 0

    def reset(self, context) -> None:
        pass

    def plan(self, observation) -> Trajectory:
        self.calls += 1
        v = float(observation.ego_state[0])
        return Trajectory(HORIZON, v * HORIZON, 0 * HORIZON, 0 * HORIZON, "ego")


class ScriptedCar:
    """A second controlled vehicle: takes a background car over on the first step and drives a fixed
    world-frame script (its lane, drifting 1 m left over 2 s, at its speed)."""

    def __init__(self, session, lanemap, vid: str):
        self.session, self.lanemap, self.target = session, lanemap, vid
        self.vehicle_id, self.events, self.car, self.seen = None, [], None, []

    def overwrite(self, states) -> None:
        if self.car is not None:
            self.car.write_into(states)

    def act(self, k, states, history) -> None:
        self.seen.append(bool(states.controlled[states.row(EGO_ID)]))
        if self.car is None:
            api, r = self.session.api, states.row(self.target)
            api.route.add("scripted", list(api.vehicle.getRoute(self.target)))
            params = params_for_size(float(states.length[r]), float(states.width[r]))
            ext = ExternalVehicle(api, self.target, "scripted", api.vehicle.getTypeID(self.target), params, self.lanemap)
            ext.detach(self.target)
            self.car = ControlledVehicle.take_over(ext, states, 0.1)
            st, v = self.car.state, float(states.speed[r])
            c, s = np.cos(st.heading), np.sin(st.heading)
            lat = np.clip(HORIZON / 2.0, 0, 1)
            self.script = Trajectory(HORIZON, st.x + c * v * HORIZON - s * lat, st.y + s * v * HORIZON + c * lat,
                                     np.full_like(HORIZON, st.heading), "world")
            self.start, self.vehicle_id = k, self.target
        self.car.follow(self.script, (k - self.start) * 0.1)

    def extras(self, steps: int) -> dict:
        return {}


@pytest.mark.slow
def test_closed_loop_drives_a_scripted_ego_and_a_scripted_second_vehicle():
    scene = prepare_scene(SceneConfig(duration=2.0, density=12.0, ego_start=400.0, seed=3))
    with tempfile.TemporaryDirectory() as tmp:
        session = start_session(scene, write_demand(scene, Path(tmp) / "routes.rou.xml"))
        try:
            ego = insert_ego(session, scene, external=True)
            states = session.read_states()
            e = states.row(EGO_ID)
            others = [i for i in range(len(states)) if i != e]
            near = min(others, key=lambda i: np.hypot(states.x[i] - states.x[e], states.y[i] - states.y[e]))
            car = ScriptedCar(session, scene.lanemap, states.ids[near])
            planner = Straight()
            loop = ClosedLoop(session, scene.lanemap, ego, planner, ObservationBuilder(scene.lanemap),
                              scene.route_lanes, scene.route_edges, LoopConfig(duration=2.0, progress=False),
                              agents=(car,))
            log = loop.run().log
            truth = car.car.state
        finally:
            session.close()
    assert planner.calls == log.num_steps == 20
    a, e = int(np.flatnonzero(log.role == ROLE_ADVERSARY)[0]), log.ego_index
    assert log.agent_ids[a] == car.target and all(car.seen)  # the ego's row is its truth, marked controlled
    v0 = log.speed[0, e]
    np.testing.assert_allclose(log.speed[:, e], v0, atol=0.05)  # straight ahead at its speed
    assert np.ptp(log.heading[:, e]) < 1e-3
    # the second vehicle drifted left along its script: moving left of its first heading, towards the 1 m of its script
    h0 = log.heading[0, a]
    lat = -np.sin(h0) * (log.x[:, a] - log.x[0, a]) + np.cos(h0) * (log.y[:, a] - log.y[0, a])
    assert 0.1 < lat[-1] < 1.0 and np.all(np.diff(lat) > -0.02)  # (the tracker lags a lateral ramp)
    assert np.isfinite(log.ego_plan).any() and truth.speed == pytest.approx(log.speed[-1, a], abs=0.5)
