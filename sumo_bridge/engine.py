"""The closed-loop engine: step SUMO, let every controlled vehicle plan and track, record.

One step (the architecture page, docs/): read every vehicle once; every agent writes its controlled vehicle's
truth over SUMO's echo (the step's one state, its `controlled` mask set); the history appends it; the
ego's collisions are checked; every agent acts (the ego's planner, the adversary, a replayed background:
plan when due, track, push into SUMO); SUMO steps. The engine's oriented-box check records `collision`
events and can end a run early (stop_on_collision); the metrics recompute collisions from the run log.
A wall-clock `timeout_s` stops the stepping (end reason "timeout"); the run log holds what ran.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from tqdm import tqdm

from networks.lanemap import LaneMap

from .controlled import ControlledVehicle
from .external import ExternalVehicle
from .geometry import box_corners, boxes_overlap
from .history import AgentHistory
from .observation import ObservationBuilder
from .planned import PlannedVehicle
from .planner import Planner, plan_points
from .runlog import ROLE_ADVERSARY, ROLE_BACKGROUND, ROLE_EGO, RunLog
from .session import SumoSession
from .states import VehicleStates
from .vehicle import VehicleParams


@dataclass
class LoopConfig:
    duration: float = 20.0
    replan_every: int = 1  # steps between plans
    stop_on_collision: bool = False
    timeout_s: float | None = None  # wall-clock seconds of stepping; then the loop ends with reason "timeout"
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


class Agent(Protocol):
    """Whatever drives vehicles from Python: the planned ego, the adversary, a replayed background."""

    vehicle_id: str | None  # its controlled vehicle's SUMO id once it drives (None: none of its own)
    events: list[dict]

    def overwrite(self, states: VehicleStates) -> None:
        """Replace SUMO's echo of its pose in `states` by its own truth (before the history records it)."""

    def act(self, k: int, states: VehicleStates, history: AgentHistory) -> None:
        """Plan / track / push for step k, before SUMO steps (the ego acts first)."""

    def extras(self, steps: int) -> dict[str, np.ndarray]:
        """Recordings for RunLog.extras (e.g. adv_plan [T, H, 3])."""


@dataclass
class LoopResult:
    log: RunLog
    end_reason: str
    timings: StepTimings
    events: list[dict] = field(default_factory=list)


class ClosedLoop:
    """Runs the ego under `planner` beside the other `agents`, or, with planner=None, lets SUMO drive the
    ego (the nominal rollout)."""

    def __init__(self, session: SumoSession, lanemap: LaneMap, ego: ExternalVehicle, planner: Planner | None,
                 builder: ObservationBuilder | None, route_lanes: np.ndarray, route_edges: list[str],
                 config: LoopConfig = LoopConfig(), agents: tuple = ()):
        self.session, self.lanemap, self.ego, self.planner = session, lanemap, ego, planner
        self.agents = tuple(agents)  # other agents (the adversary, a replayed background)
        self.builder, self.route_lanes, self.config = builder, np.asarray(route_lanes), config
        self.params: VehicleParams = ego.params
        self.dt = session.config.step_length
        self.history = AgentHistory(self.dt, num_signals=len(lanemap.signals))
        self.events: list[dict] = []
        self.timings = StepTimings()
        self._collided: set[str] = set()
        self._last_edge = int(lanemap.edge_index[route_edges[-1]])  # the run ends near this edge's end

    def _planned_ego(self, steps: int) -> PlannedVehicle | None:
        """The ego as a controlled vehicle, from where SUMO inserted it, when a planner drives it."""
        if self.planner is None:
            return None
        states = self.session.read_states()
        if self.ego.id not in states.ids:
            raise RuntimeError(f"ego {self.ego.id} is not in the simulation")
        vehicle = ControlledVehicle.take_over(self.ego, states, self.dt)
        return PlannedVehicle(vehicle, self.planner, self.builder, self.lanemap, self.route_lanes, steps,
                              self.config.replan_every, self.timings)

    # ---- the loop --------------------------------------------------------------------------
    def run(self) -> LoopResult:
        cfg, dt = self.config, self.dt
        steps = int(round(cfg.duration / dt))
        ego = self._planned_ego(steps)
        agents = ((ego,) if ego is not None else ()) + self.agents
        t0 = self.session.time
        bar = tqdm(total=steps, desc=cfg.desc, disable=not cfg.progress, unit="step", leave=False)
        try:
            k, end_reason = self._steps(steps, ego, agents, t0, bar)
        finally:
            bar.close()
            for agent in agents:  # the planners' threads
                close = getattr(agent, "close", None)
                if close is not None:
                    close()
        log = self._runlog(ego, agents)
        log.events.append({"t": round(k * dt, 3), "kind": "end", "reason": end_reason})
        return LoopResult(log, end_reason, self.timings, log.events)

    def _steps(self, steps: int, ego: PlannedVehicle | None, agents: tuple, t0: float, bar) -> tuple[int, str]:
        """Step until the duration or an end condition; (steps recorded, end reason)."""
        cfg, dt = self.config, self.dt
        end_reason = "duration"
        start = time.perf_counter()
        k = 0
        for k in range(steps):
            tic = time.perf_counter()
            if k and cfg.timeout_s is not None and tic - start >= cfg.timeout_s:
                end_reason = "timeout"
                self.events.append({"t": round(k * dt, 3), "kind": "timeout", "timeout_s": cfg.timeout_s,
                                    "wall_s": round(tic - start, 3)})
                break
            states = self.session.read_states()
            toc = time.perf_counter()
            self.timings.read += toc - tic
            if self.ego.id not in states.ids:
                end_reason = "ego_left_network"
                if self.ego.gone:  # taken out by its push: SUMO had it on no lane
                    self.events.append({"t": round(k * dt, 3), "kind": "ego_removed", "reason": self.ego.gone})
                break
            for agent in agents:  # our state is the truth for the controlled vehicles, SUMO only echoes it
                agent.overwrite(states)
            self.history.append(self.session.time - t0, states, self.session.read_signals(self.lanemap.signals))
            hit = self._check_collisions(states, k * dt)
            if hit and cfg.stop_on_collision:
                end_reason = "collision"
                k += 1
                break
            reason = self._end_of_route(states, states.row(self.ego.id))
            if reason:
                end_reason = reason
                k += 1
                break
            self.timings.bridge += time.perf_counter() - toc
            for agent in agents:
                tic = time.perf_counter()
                agent.act(k, states, self.history)
                if agent is not ego:
                    self.timings.agents += time.perf_counter() - tic
            tic = time.perf_counter()
            self.session.step()
            self.timings.sumo_step += time.perf_counter() - tic
            self.timings.steps += 1
            bar.update(1)
        else:
            k = steps
        return k, end_reason

    def _check_collisions(self, states, t: float) -> bool:
        """Own oriented-box check of the ego against every vehicle; records each track's first overlap."""
        r = states.row(self.ego.id)
        near = np.flatnonzero(np.hypot(states.x - states.x[r], states.y - states.y[r]) < 15.0)
        near = near[near != r]
        if not len(near):
            return False
        rows = np.concatenate([[r], near])  # corners of the ego and its neighbours only, not of the whole network
        corners = box_corners(states.x[rows], states.y[rows], states.heading[rows], states.length[rows],
                              states.width[rows])
        hit = boxes_overlap(corners[:1], corners[1:])[0]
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

    def _runlog(self, ego: PlannedVehicle | None, agents: tuple) -> RunLog:
        h = self.history.trimmed()
        ids = np.array(self.history.ids)
        role = np.full(len(ids), ROLE_BACKGROUND, np.int8)
        T = len(h["t"])
        extras = {"signal_state": h["signals"]} if h["signals"].shape[1] else {}
        events = list(self.events)
        for agent in agents:
            if agent is not ego and agent.vehicle_id in self.history.column:
                role[self.history.column[agent.vehicle_id]] = ROLE_ADVERSARY
            extras.update(agent.extras(T))
            events += agent.events
        role[self.history.column[self.ego.id]] = ROLE_EGO
        events.sort(key=lambda e: e["t"])
        plans = ego.plans[:T] if ego is not None else np.full((T, plan_points(self.dt), 3), np.nan)
        steer = ego.steer[:T] if ego is not None else np.zeros(T)
        return RunLog(dt=self.dt, t=h["t"], agent_ids=ids, role=role, length=h["length"], width=h["width"],
                      x=h["x"], y=h["y"], heading=h["heading"], speed=h["speed"], accel=h["accel"],
                      ego_plan=plans, ego_steer=steer, ego_params=self.params, events=events, extras=extras)
