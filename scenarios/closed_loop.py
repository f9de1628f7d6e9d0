"""One closed-loop run: the caller builds a `RunSetup`, `drive` runs it, `run` runs, scores and writes it.

This is the one place a closed loop is put together (session, ego, planner, observation builder, other
agents), whatever the run: a scene of traffic, an OpenSCENARIO script, the SUMO-driven rollout. A `World`
is where a run happens: it knows how to start SUMO with the ego in, what the planner may know of it, the
expert of its progress metric and how result.json describes it. The split follows nuplan-devkit's
simulation set-up / simulation / runner: the set-up is data, the run is one function.
"""
from __future__ import annotations

import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Protocol

import numpy as np

from networks.lanemap import LaneMap
from planners.registry import PlannerRef, load_planner
from sumo_bridge.engine import ClosedLoop, LoopConfig, LoopResult
from sumo_bridge.external import ExternalVehicle
from sumo_bridge.guard import GuardedPlanner
from sumo_bridge.observation import ObservationBuilder, ObservationConfig
from sumo_bridge.planner import DEFAULT_PLAN_TIMEOUT_S, ROLE_EGO, PlannerContext, planner_observation_config
from sumo_bridge.runlog import RunLog
from sumo_bridge.session import SumoSession
from sumo_bridge.vehicle import VehicleParams

from .metrics import score_run
from .replay import write_replay
from .rundir import make_run_dir, versions, write_result

FAULT_EVENTS = ("planner_fault", "planner_timeout")


@dataclass
class Stage:
    """A started world, ready for the loop's first step: SUMO with the ego in, and what planners know of it."""

    session: SumoSession
    ego: ExternalVehicle
    lanemap: LaneMap
    net_path: Path
    route_edges: list[str]
    route_lanes: np.ndarray
    params: VehicleParams
    agents: tuple = ()  # agents the world brings itself (an OpenSCENARIO file's scripted vehicles)


class World(Protocol):
    """Where a run happens (a scene of traffic, an OpenSCENARIO script)."""

    seed: int
    duration: float
    stop_on_collision: bool
    warnings: list[str]
    lanemap: LaneMap

    def start(self, external: bool, fcd_path: Path | None = None, gui: bool = False,
              work_dir: Path | None = None) -> Stage:
        """Start SUMO and put the ego in (external=False: SUMO keeps driving it); files go to `work_dir`."""

    def expert(self, progress: bool) -> np.ndarray | None:
        """[T, 2] box-centre path of the progress metric's expert, or None where there is none."""

    def describe(self) -> dict:
        """What result.json's config says of the world."""

    def label(self) -> str:
        """A short name for run directories."""


# (session, stage, the ego planner's context, the run's observation builder) -> other agents for the loop
AgentFactory = Callable[[SumoSession, Stage, PlannerContext, ObservationBuilder], tuple]


@dataclass
class RunSetup:
    """Everything one run needs, built before SUMO starts. planner=None: SUMO drives the ego (the rollout)."""

    world: World
    planner: str | PlannerRef | None = "idm"  # a spec, or one parsed already (its file placed by the batch)
    guidance: str | None = None  # a [guidance] TOML file for a diffusion ego (planners.guidance.named resolves it)
    agents: AgentFactory | None = None
    plan_timeout: float = DEFAULT_PLAN_TIMEOUT_S  # s per reset() / plan() of the ego planner (sumo_bridge.guard)
    timeout: float | None = None  # wall-clock s of stepping; then the run ends with reason "timeout"
    progress: bool = True
    gui: bool = False
    desc: str = "closed loop"

    def __post_init__(self) -> None:
        if self.guidance is not None:  # a preset's name or a file, resolved once
            from planners.guidance.named import guidance_path

            self.guidance = str(guidance_path(self.guidance))

    @property
    def planner_spec(self) -> str | None:
        """The planner as the user named it (run names, result.json, tables)."""
        return self.planner.spec if isinstance(self.planner, PlannerRef) else self.planner

    def loop_config(self) -> LoopConfig:
        w = self.world
        return LoopConfig(duration=w.duration, stop_on_collision=w.stop_on_collision, timeout_s=self.timeout,
                          progress=self.progress, desc=self.desc)


@dataclass
class Driven:
    """What `drive` returns: the loop's result, and the planner budget that was in force."""

    loop: LoopResult
    step_length: float
    plan_timeout_s: float | None


@dataclass
class RunOutcome:
    run_dir: Path
    result: dict
    log: RunLog | None = field(default=None, repr=False)


def load(setup: RunSetup) -> GuardedPlanner | None:
    """The set-up's planner behind its guard (None: SUMO drives the ego); a bad spec fails here, before SUMO."""
    if setup.planner is None:
        return None
    return GuardedPlanner(load_planner(setup.planner, setup.guidance), setup.plan_timeout)


def drive(setup: RunSetup, fcd_path: Path | None = None, work_dir: Path | None = None,
          agent: GuardedPlanner | None = None) -> Driven:
    """Start the world, put the planner (if any; `agent`: already loaded by `load`) and the agents around the
    ego, and step to the end."""
    agent = agent if agent is not None else load(setup)
    try:
        stage = setup.world.start(external=agent is not None, fcd_path=fcd_path, gui=setup.gui, work_dir=work_dir)
    except BaseException:
        if agent is not None:
            agent.close()
        raise
    session = stage.session
    try:
        builder, others = None, stage.agents
        if agent is not None:
            context = PlannerContext(net_path=stage.net_path, lanemap=stage.lanemap, route_edges=stage.route_edges,
                                     route_lanes=stage.route_lanes, dt=session.config.step_length,
                                     vehicle=stage.params, seed=setup.world.seed)
            agent.reset(context.for_role(ROLE_EGO))  # never raises for the planner: a fault is an event
            # one builder for the run: the ego planner's sizes by default, the adversary asks with its model's
            builder = ObservationBuilder(stage.lanemap, planner_observation_config(agent, ObservationConfig()),
                                         ego_params=stage.params)
            if setup.agents is not None:
                others = tuple(others) + tuple(setup.agents(session, stage, context, builder))
        loop = ClosedLoop(session, stage.lanemap, stage.ego, agent, builder, stage.route_lanes, stage.route_edges,
                          setup.loop_config(), agents=others)
        result = loop.run()
    finally:
        if agent is not None:
            agent.close()  # the planner's thread
        session.close()  # also flushes fcd.xml
    return Driven(result, session.config.step_length, agent.guard.budget_s if agent is not None else None)


def run(setup: RunSetup, out: str | Path = "runs", name: str | None = None, stamp: bool = True,
        extra: dict | None = None) -> RunOutcome:
    """Drive `setup` and write OUT/<run-id>/ (result.json, runlog.npz, fcd.xml, the sumo-gui replay).

    stamp=False names the run directory `name` exactly instead of <timestamp>-<name>; `extra` is merged
    into result.json.
    """
    if setup.planner is None:
        raise ValueError("a written run needs a planner (planner=None is the SUMO-driven rollout: use drive)")
    wall = time.perf_counter()
    world = setup.world
    agent = load(setup)
    try:
        rundir = make_run_dir(out, name or f"{slug(setup.planner_spec)}-{slug(world.label())}-s{world.seed}",
                              stamp=stamp)
    except BaseException:
        agent.close()
        raise
    driven = drive(setup, fcd_path=rundir / "fcd.xml", work_dir=rundir, agent=agent)
    outcome = driven.loop
    outcome.log.save(rundir / "runlog.npz")
    metrics = score_run(outcome.log, world.lanemap, world.expert(setup.progress))
    result = {
        "run_id": rundir.name,
        "config": {**world.describe(), "planner": setup.planner_spec,
                   "guidance": Path(setup.guidance).read_text() if setup.guidance else None,
                   "step_length": driven.step_length, "plan_timeout_s": driven.plan_timeout_s,
                   "timeout_s": setup.timeout},
        "versions": versions(),
        "end_reason": outcome.end_reason,
        "duration_s": float(outcome.log.t[-1]) if len(outcome.log.t) else 0.0,
        "num_vehicles": int(len(outcome.log.agent_ids)),
        "warnings": list(world.warnings),
        "metrics": metrics,
        "planner_faults": sum(e["kind"] in FAULT_EVENTS for e in outcome.events),
        "events": outcome.events,
        "timings_ms_per_step": outcome.timings.per_step_ms(),
        "wall_time_s": time.perf_counter() - wall,
        **(extra or {}),
    }
    write_result(rundir, result)
    write_replay(rundir)  # every run can be watched again: sumo-gui -c RUN/replay.sumocfg
    return RunOutcome(rundir, result, outcome.log)


def slug(text: str) -> str:
    """A file-name-safe short form of a planner spec or a network's name."""
    return re.sub(r"[^A-Za-z0-9]+", "-", Path(text).name.replace(".net.xml", "")).strip("-")[:40] or "run"
