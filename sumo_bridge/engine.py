"""The closed-loop engine: step SUMO, plan, track, push, check collisions, record.

One step (ARCHITECTURE "One step of the closed loop"): read every vehicle once, append to the
history, build the ego's observation, ask the planner, track the plan with LQR on a bicycle model,
push the pose into SUMO, step SUMO. The engine's own oriented-box check is the source of truth for
collisions; SUMO's collision list is recorded beside it.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from tqdm import tqdm

from networks.lanemap import LaneMap

from .external import ExternalVehicle, Pose
from .geometry import box_corners, boxes_overlap
from .history import AgentHistory
from .kinematics import BicycleState, bicycle_step, yaw_rate
from .observation import ObservationBuilder, observed_route
from .planner import PLAN_HORIZON_S, Planner, braking_fallback
from .runlog import ROLE_ADVERSARY, ROLE_BACKGROUND, ROLE_EGO, RunLog
from .session import SumoSession
from .states import VehicleStates
from .tracked import shift_plan
from .tracker import LQRTracker
from .trajectory import Trajectory
from .vehicle import VehicleParams, center_to_rear_axle, rear_axle_to_center

PLAN_POINTS = int(round(PLAN_HORIZON_S / 0.1)) + 1


@dataclass
class LoopConfig:
    duration: float = 20.0
    replan_every: int = 1  # steps between plans
    stop_on_collision: bool = False
    progress: bool = True
    desc: str = "closed loop"


@dataclass
class StepTimings:
    """Seconds spent per phase, summed over the run."""

    sumo_step: float = 0.0
    read: float = 0.0
    observation: float = 0.0
    planner: float = 0.0
    bridge: float = 0.0  # history, tracking, push, ghost, collision check, bookkeeping
    agents: float = 0.0  # other external agents (the adversary): their observation, model and tracking
    steps: int = 0
    plans: int = 0

    def per_step_ms(self) -> dict[str, float]:
        n = max(self.steps, 1)
        out = {k: 1e3 * getattr(self, k) / n for k in ("sumo_step", "read", "observation", "planner", "bridge", "agents")}
        out["planner_per_call"] = 1e3 * self.planner / max(self.plans, 1)
        out["observation_per_call"] = 1e3 * self.observation / max(self.plans, 1)
        return out


class ExternalAgent(Protocol):
    """Another vehicle driven from Python beside the ego (the adversary); the engine calls it each step."""

    vehicle_id: str | None  # its SUMO id once it drives (recorded with ROLE_ADVERSARY)
    events: list[dict]

    def overwrite(self, states: VehicleStates) -> None:
        """Replace SUMO's echo of its pose in `states` by its own state (before the history records it)."""

    def act(self, k: int, states: VehicleStates, history: AgentHistory) -> None:
        """Plan / track / push for step k, after the ego moved and before SUMO steps."""

    def extras(self, steps: int) -> dict[str, np.ndarray]:
        """Recordings for RunLog.extras (e.g. adv_plan [T, H, 3])."""


@dataclass
class LoopResult:
    log: RunLog
    end_reason: str
    timings: StepTimings
    events: list[dict] = field(default_factory=list)


class ClosedLoop:
    """Runs one external ego (planner-driven) or, with planner=None, lets SUMO drive it (the expert)."""

    def __init__(self, session: SumoSession, lanemap: LaneMap, ego: ExternalVehicle, planner: Planner | None,
                 builder: ObservationBuilder | None, route_lanes: np.ndarray, route_edges: list[str],
                 config: LoopConfig = LoopConfig(), agents: tuple = ()):
        self.session, self.lanemap, self.ego, self.planner = session, lanemap, ego, planner
        self.agents = tuple(agents)  # other externally driven vehicles (ExternalAgent), e.g. the adversary
        self.builder, self.route_lanes, self.config = builder, np.asarray(route_lanes), config
        self.params: VehicleParams = ego.params
        self.dt = session.config.step_length
        self.tracker = LQRTracker(self.params, self.dt)
        self.history = AgentHistory(self.dt)
        self.events: list[dict] = []
        self.timings = StepTimings()
        self._collided: set[str] = set()
        self._predictions: dict[int, np.ndarray] = {}  # step -> [M, H, 2] world frame, from planners that predict
        self._route_set = set(int(i) for i in self.route_lanes)
        self._last_edge = int(lanemap.edge_index[route_edges[-1]])  # the run ends near this edge's end

    # ---- one-time set-up -------------------------------------------------------------------
    def _initial_state(self) -> BicycleState:
        st = self.session.read_states()
        if self.ego.id not in st.ids:
            raise RuntimeError(f"ego {self.ego.id} is not in the simulation")
        r = st.row(self.ego.id)
        rx, ry = center_to_rear_axle(st.x[r], st.y[r], st.heading[r], self.params)
        return BicycleState(float(rx), float(ry), float(st.heading[r]), float(st.speed[r]), 0.0)

    # ---- the loop --------------------------------------------------------------------------
    def run(self) -> LoopResult:
        cfg, dt, api = self.config, self.dt, self.session.api
        steps = int(round(cfg.duration / dt))
        plans = np.full((steps, PLAN_POINTS, 3), np.nan)
        steer = np.zeros(steps)
        state = self._initial_state()
        accel = 0.0
        ref: Trajectory | None = None
        end_reason = "duration"
        t0 = self.session.time
        bar = tqdm(total=steps, desc=cfg.desc, disable=not cfg.progress, unit="step", leave=False)
        k = 0
        for k in range(steps):
            tic = time.perf_counter()
            states = self.session.read_states()
            toc = time.perf_counter()
            self.timings.read += toc - tic
            if self.ego.id not in states.ids:
                end_reason = "ego_left_network"
                break
            r = states.row(self.ego.id)
            if self.planner is not None:  # our state is the truth for the ego, SUMO only echoes it
                states.x[r], states.y[r] = rear_axle_to_center(state.x, state.y, state.heading, self.params)
                states.heading[r], states.speed[r], states.accel[r] = state.heading, state.speed, accel
            for agent in self.agents:
                agent.overwrite(states)
            self.history.append(self.session.time - t0, states)
            hit = self._check_collisions(states, k * dt)
            if hit and cfg.stop_on_collision:
                end_reason = "collision"
                k += 1
                break
            reason = self._end_of_route(states, r)
            if reason:
                end_reason = reason
                k += 1
                break
            tic2 = time.perf_counter()
            if self.planner is not None:
                if ref is None or k % cfg.replan_every == 0:
                    ego_state = np.array([state.speed, accel, yaw_rate(state, self.params), state.steer])
                    ref = self._plan(ego_state, state, k * dt, k)
                plans[k] = _resample(ref, dt)
                tic3 = time.perf_counter()
                accel, steer_rate = self.tracker.control(state, _shift(ref, k, cfg.replan_every, dt))
                state = bicycle_step(state, accel, steer_rate, dt, self.params)
                steer[k] = state.steer
                cx, cy = rear_axle_to_center(state.x, state.y, state.heading, self.params)
                self.ego.push(Pose(float(cx), float(cy), state.heading, state.speed, accel))
                self.timings.bridge += time.perf_counter() - tic3
            self.timings.bridge += (tic2 - toc)
            tic5 = time.perf_counter()
            for agent in self.agents:
                agent.act(k, states, self.history)
            self.timings.agents += time.perf_counter() - tic5
            tic4 = time.perf_counter()
            self.session.step()
            self.timings.sumo_step += time.perf_counter() - tic4
            self.timings.steps += 1
            bar.update(1)
        else:
            k = steps
        bar.close()
        log = self._runlog(plans[:k], steer[:k])
        log.events.append({"t": round(k * dt, 3), "kind": "end", "reason": end_reason})
        return LoopResult(log, end_reason, self.timings, log.events)

    def _plan(self, ego_state: np.ndarray, state: BicycleState, t: float, k: int) -> Trajectory:
        """Ask the planner; any exception, NaN or malformed answer becomes a braking fallback and an event."""
        tic = time.perf_counter()
        cx, cy = rear_axle_to_center(state.x, state.y, state.heading, self.params)
        route = observed_route(self.builder.config, self.lanemap, np.array([cx, cy]), np.array([state.heading]),
                               self.route_lanes)
        obs = self.builder.build(self.history, self.ego.id, route, ego_state=ego_state)
        tic2 = time.perf_counter()
        self.timings.observation += tic2 - tic
        try:
            traj = self.planner.plan(obs)
            if not isinstance(traj, Trajectory):
                raise TypeError(f"plan() returned {type(traj).__name__}, not a Trajectory")
            traj.validate()
            pred = getattr(self.planner, "neighbor_predictions", None)
            if pred is not None and np.ndim(pred) == 3:
                self._predictions[k] = obs.to_world(np.asarray(pred, float)[..., :2])
        except Exception as err:  # a planner fault must never stop the run
            self.events.append({"t": round(t, 3), "kind": "planner_fault", "error": f"{type(err).__name__}: {err}"})
            traj = braking_fallback(state.speed, dt=self.dt)
        self.timings.planner += time.perf_counter() - tic2
        self.timings.plans += 1
        return traj.to_world(*obs.origin)

    def _check_collisions(self, states, t: float) -> bool:
        """Own oriented-box check of the ego against every vehicle; records each track's first overlap."""
        r = states.row(self.ego.id)
        corners = box_corners(states.x, states.y, states.heading, states.length, states.width)
        near = np.flatnonzero(np.hypot(states.x - states.x[r], states.y - states.y[r]) < 15.0)
        near = near[near != r]
        if not len(near):
            return False
        hit = boxes_overlap(corners[r:r + 1], corners[near])[0]
        new = False
        for j in near[hit]:
            other = states.ids[j]
            if other not in self._collided:
                self._collided.add(other)
                self.events.append({"t": round(t, 3), "kind": "collision", "ego": self.ego.id, "other": other,
                                    "ego_speed": float(states.speed[r]), "other_speed": float(states.speed[j])})
                new = True
        return new

    def _end_of_route(self, states, r: int) -> str:
        xy = np.array([[states.x[r], states.y[r]]])
        lane = int(self.lanemap.match(xy, np.array([states.heading[r]]))[0])
        if lane < 0:
            return "ego_left_network"
        if self.lanemap.edge_of[lane] == self._last_edge:
            s, _ = self.lanemap.frenet(xy, np.array([lane]))
            if self.lanemap.length[lane] - s[0] < self.params.length + 5.0:
                return "route_end"
        return ""

    def _runlog(self, plans: np.ndarray, steer: np.ndarray) -> RunLog:
        h = self.history.trimmed()
        ids = np.array(self.history.ids)
        role = np.full(len(ids), ROLE_BACKGROUND, np.int8)
        role[self.history.column[self.ego.id]] = ROLE_EGO
        T = len(h["t"])
        extras = {}
        events = list(self.events)
        for agent in self.agents:
            if agent.vehicle_id in self.history.column:
                role[self.history.column[agent.vehicle_id]] = ROLE_ADVERSARY
            extras.update(agent.extras(T))
            events += agent.events
        events.sort(key=lambda e: e["t"])
        if self._predictions:
            M, H = max(p.shape[0] for p in self._predictions.values()), max(p.shape[1] for p in self._predictions.values())
            pred = np.full((T, M, H, 2), np.nan)
            for k, p in self._predictions.items():
                if k < T:
                    pred[k, : p.shape[0], : p.shape[1]] = p
            extras["neighbor_pred"] = pred
        return RunLog(dt=self.dt, t=h["t"], agent_ids=ids, role=role, length=h["length"], width=h["width"],
                      x=h["x"], y=h["y"], heading=h["heading"], speed=h["speed"], accel=h["accel"],
                      ego_plan=plans[:T], ego_steer=steer[:T], ego_params=self.params, events=events,
                      extras=extras)


def _resample(traj: Trajectory, dt: float) -> np.ndarray:
    """[PLAN_POINTS, 3] of the world-frame plan at dt spacing (NaN beyond its end)."""
    t = np.arange(PLAN_POINTS) * dt
    out = np.full((PLAN_POINTS, 3), np.nan)
    inside = t <= traj.t[-1] + 1e-9
    out[inside, 0] = np.interp(t[inside], traj.t, traj.x)
    out[inside, 1] = np.interp(t[inside], traj.t, traj.y)
    out[inside, 2] = np.interp(t[inside], traj.t, np.unwrap(traj.heading))
    return out


def _shift(traj: Trajectory, k: int, every: int, dt: float) -> Trajectory:
    """The part of a plan made `k % every` steps ago that lies ahead of now."""
    return shift_plan(traj, (k % every) * dt)
