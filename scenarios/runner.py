"""Run one scenario end to end: scene, closed loop, expert, metrics, run directory."""
from __future__ import annotations

import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from planners.registry import load_planner
from sumo_bridge.engine import ClosedLoop, LoopConfig
from sumo_bridge.guard import GuardedPlanner
from sumo_bridge.observation import ObservationBuilder, ObservationConfig
from sumo_bridge.planner import DEFAULT_PLAN_TIMEOUT_S, PlannerContext, planner_observation_config
from sumo_bridge.runlog import RunLog
from sumo_bridge.session import SumoSession

from .metrics import score_run
from .nominal import NominalScenario
from .replay import write_replay
from .rollout import Rollout, cached_expert_path
from .rundir import make_run_dir, versions, write_result
from .scene import Scene, insert_ego, prepare_scene, start_session, write_demand


@dataclass
class RunOutcome:
    run_dir: Path
    result: dict
    log: RunLog | None = field(default=None, repr=False)


# (session, scene, the ego planner's context, the run's observation builder) -> other agents for the loop
AgentFactory = Callable[[SumoSession, Scene, PlannerContext, ObservationBuilder], tuple]


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "-", Path(text).name.replace(".net.xml", "")).strip("-")[:40] or "run"


def run_nominal(scn: NominalScenario, planner: str = "idm", out: str | Path = "runs", progress: bool = True,
                gui: bool = False, guidance: str | None = None, agents: AgentFactory | None = None,
                name: str | None = None, extra: dict | None = None, rollout: Rollout | None = None,
                stamp: bool = True, plan_timeout: float = DEFAULT_PLAN_TIMEOUT_S,
                timeout: float | None = None) -> RunOutcome:
    """Closed-loop run of `planner` in the nominal scene; writes OUT/<run-id>/ and returns its result.

    `agents` adds externally driven vehicles beside the ego (the stress bench's adversary); `extra`
    is merged into result.json; `rollout` is the scene's nominal rollout when the caller has it (the
    batch engine), else the expert comes from the disk cache; stamp=False names the run directory
    `name` exactly instead of <timestamp>-<name>. `plan_timeout`: seconds each reset() / plan() of the
    ego planner may take (sumo_bridge.guard); `timeout`: wall-clock seconds
    of closed-loop stepping, after which the run ends with reason "timeout" and is scored over what ran.
    """
    wall = time.perf_counter()
    if guidance is not None:  # a preset's name or a file
        from planners.guidance.named import guidance_path

        guidance = str(guidance_path(guidance))
    agent = GuardedPlanner(load_planner(planner, guidance), plan_timeout)
    scene = prepare_scene(scn)
    run = make_run_dir(out, name or f"{_slug(planner)}-{_slug(scn.network)}-s{scn.seed}", stamp=stamp)
    route_file = write_demand(scene, run / "routes.rou.xml")
    session = start_session(scene, route_file, fcd_path=run / "fcd.xml", gui=gui)
    try:
        ego = insert_ego(session, scene, external=True)
        context = PlannerContext(net_path=scene.net_path, lanemap=scene.lanemap, route_edges=scene.route_edges,
                                 route_lanes=scene.route_lanes, dt=session.config.step_length,
                                 vehicle=scene.params, seed=scn.seed)
        agent.reset(context)  # never raises for the planner: a failure is an event and the fallback all run
        # one builder for the run: the ego planner's sizes by default, the adversary asks with its model's
        builder = ObservationBuilder(scene.lanemap, planner_observation_config(agent, ObservationConfig()),
                                     ego_params=scene.params)
        others = agents(session, scene, context, builder) if agents is not None else ()
        loop = ClosedLoop(session, scene.lanemap, ego, agent, builder,
                          scene.route_lanes, scene.route_edges,
                          LoopConfig(duration=scn.duration, timeout_s=timeout, progress=progress, desc="closed loop"),
                          agents=others)
        outcome = loop.run()
    finally:
        agent.close()  # the planner's thread
        session.close()  # also flushes fcd.xml
    outcome.log.save(run / "runlog.npz")
    expert = rollout.expert_path() if rollout is not None else cached_expert_path(scene, progress=progress)
    metrics = score_run(outcome.log, scene.lanemap, expert)
    faults = [e for e in outcome.events if e["kind"] in ("planner_fault", "planner_timeout")]
    result = {
        "run_id": run.name,
        "config": {"scenario": scn.to_dict(), "planner": planner, "net_path": str(scene.net_path),
                   "guidance": Path(guidance).read_text() if guidance else None,
                   "route_edges": scene.route_edges, "route_reason": scene.route_reason,
                   "step_length": session.config.step_length,
                   "plan_timeout_s": agent.guard.budget_s, "timeout_s": timeout,
                   "ego": {"edge": scene.ego_edge, "lane": scene.ego_lane, "pos": scene.ego_pos,
                           "speed": scene.ego_speed}},
        "versions": versions(),
        "end_reason": outcome.end_reason,
        "duration_s": float(outcome.log.t[-1]) if len(outcome.log.t) else 0.0,
        "num_vehicles": int(len(outcome.log.agent_ids)),
        "warnings": scene.warnings,
        "metrics": metrics,
        "planner_faults": len(faults),
        "events": outcome.events,
        "timings_ms_per_step": outcome.timings.per_step_ms(),
        "wall_time_s": time.perf_counter() - wall,
        **(extra or {}),
    }
    write_result(run, result)
    write_replay(run)  # every run can be watched again: sumo-gui -c RUN/replay.sumocfg
    return RunOutcome(run, result, outcome.log)
