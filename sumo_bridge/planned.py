"""The ego: a controlled vehicle whose plans come from a Planner, through the run's observation builder.

It is an agent of the closed loop like any other controlled vehicle (sumo_bridge.engine.Agent); what
sets it apart is only who plans for it. Its planner is called through a GuardedPlanner (sumo_bridge.guard):
any exception (SystemExit included), NaN or malformed answer becomes a braking fallback and a
`planner_fault` event, a plan past its time budget a `planner_timeout` event and the fallback for the
rest of the run: a planner fault never stops the run.
"""
from __future__ import annotations

import time

import numpy as np

from networks.lanemap import LaneMap

from .controlled import ControlledVehicle
from .guard import GuardedPlanner
from .history import AgentHistory
from .kinematics import yaw_rate
from .observation import ObservationBuilder, observed_route
from .planner import DEFAULT_PLAN_TIMEOUT_S, Planner, braking_fallback, plan_points, planner_observation_config
from .states import VehicleStates
from .trajectory import Trajectory
from .vehicle import rear_axle_to_center


class PlannedVehicle:
    """An Agent for ClosedLoop: replans every `replan_every` steps, tracks the plan in force every step.

    `planner`: a GuardedPlanner (its reset's events are the first of the run), or a bare planner already
    reset, which gets a guard of `plan_timeout` seconds for this run.
    """

    def __init__(self, vehicle: ControlledVehicle, planner: Planner, builder: ObservationBuilder, lanemap: LaneMap,
                 route_lanes: np.ndarray, steps: int, replan_every: int = 1, timings=None,
                 plan_timeout: float = DEFAULT_PLAN_TIMEOUT_S):
        self._owns_guard = not isinstance(planner, GuardedPlanner)
        if self._owns_guard:
            planner = GuardedPlanner(planner, plan_timeout)
        self.vehicle, self.planner, self.builder, self.lanemap = vehicle, planner, builder, lanemap
        self.vehicle_id = vehicle.id
        self.route_lanes = np.asarray(route_lanes)
        self.dt, self.replan_every, self.timings = vehicle.dt, max(1, int(replan_every)), timings
        self.config = planner_observation_config(planner, builder.config)
        self.events: list[dict] = list(planner.reset_events)
        self.plans = np.full((steps, plan_points(self.dt), 3), np.nan)  # RunLog.ego_plan
        self.steer = np.zeros(steps)
        self._predictions: dict[int, np.ndarray] = {}  # step -> [M, H, 2] world frame, from planners that predict
        self._ref: Trajectory | None = None

    def overwrite(self, states: VehicleStates) -> None:
        self.vehicle.write_into(states)

    def act(self, k: int, states: VehicleStates, history: AgentHistory) -> None:
        v = self.vehicle
        if self._ref is None or k % self.replan_every == 0:
            st = v.state
            ego_state = np.array([st.speed, v.accel, yaw_rate(st, v.params), st.steer])
            self._ref = self._plan(ego_state, k, history)
        tic = time.perf_counter()
        self.plans[k] = _resample(self._ref, self.dt, self.plans.shape[1], v.params)
        v.follow(self._ref, (k % self.replan_every) * self.dt)
        self.steer[k] = v.state.steer
        if self.timings is not None:
            self.timings.bridge += time.perf_counter() - tic

    def close(self) -> None:
        if self._owns_guard:
            self.planner.close()

    def extras(self, steps: int) -> dict[str, np.ndarray]:
        if not self._predictions:
            return {}
        M = max(p.shape[0] for p in self._predictions.values())
        H = max(p.shape[1] for p in self._predictions.values())
        pred = np.full((steps, M, H, 2), np.nan)
        for k, p in self._predictions.items():
            if k < steps:
                pred[k, : p.shape[0], : p.shape[1]] = p
        return {"neighbor_pred": pred}

    def _plan(self, ego_state: np.ndarray, k: int, history: AgentHistory) -> Trajectory:
        """Ask the planner; any fault, timeout, NaN or malformed answer becomes a braking fallback and an event
        (none more once the planner is abandoned)."""
        tic = time.perf_counter()
        st, t = self.vehicle.state, k * self.dt
        cx, cy = self.vehicle.center()
        route = observed_route(self.config, self.lanemap, np.array([cx, cy]), np.array([st.heading]), self.route_lanes)
        obs = self.builder.build(history, self.vehicle_id, route, ego_state=ego_state, config=self.config)
        tic2 = time.perf_counter()
        try:
            traj = self.planner.plan(obs)
            if not isinstance(traj, Trajectory):
                raise TypeError(f"plan() returned {type(traj).__name__}, not a Trajectory")
            traj.validate()
            pred = getattr(self.planner, "neighbor_predictions", None)
            if pred is not None and np.ndim(pred) == 3:
                self._predictions[k] = obs.to_world(np.asarray(pred, float)[..., :2])
        except Exception as err:  # a planner fault must never stop the run (the guard lets RunAbort through)
            event = self.planner.guard.event(err, t)
            if event is not None:
                self.events.append(event)
            traj = braking_fallback(st.speed, dt=self.dt)
        if self.timings is not None:
            self.timings.observation += tic2 - tic
            self.timings.planner += time.perf_counter() - tic2
            self.timings.plans += 1
        return traj.to_world(*obs.origin)


def _resample(traj: Trajectory, dt: float, points: int, params) -> np.ndarray:
    """[points, 3] box-centre x, y, heading of the world-frame rear-axle plan at dt spacing from t = 0
    (NaN beyond its end): the layout of every plan in the run log."""
    t = np.arange(points) * dt
    out = np.full((points, 3), np.nan)
    inside = t <= traj.t[-1] + 1e-9
    x = np.interp(t[inside], traj.t, traj.x)
    y = np.interp(t[inside], traj.t, traj.y)
    out[inside, 2] = np.interp(t[inside], traj.t, np.unwrap(traj.heading))
    out[inside, 0], out[inside, 1] = rear_axle_to_center(x, y, out[inside, 2], params)
    return out

