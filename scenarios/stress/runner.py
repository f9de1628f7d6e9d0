"""One stress scene: pick the adversary, then run the ego planner without it (No-Adv) and with it (Adv).

The adversary is chosen on the first frame of the scene's nominal rollout (the ego just inserted, before
any planner has acted), by the scenario's fixed geometric rule (scenarios.stress.selection), so the choice is identical for every
planner and for both runs; a scene without a candidate is skipped with the rule's reason.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from planners.diffusion.planner import shipped_weights
from planners.guidance.planner import GuidedDiffusionPlanner
from planners.registry import PlannerRef
from sumo_bridge.planner import DEFAULT_PLAN_TIMEOUT_S, ROLE_ADVERSARY as ADVERSARY_ROLE, PlannerContext
from sumo_bridge.runlog import ROLE_ADVERSARY, RunLog

from ..closed_loop import RunOutcome, RunSetup, Stage, run
from ..metrics import (adversary_collisions, adversary_histograms, controlled_window, realism_deviation,
                       realism_floor, reference_histograms)
from ..rollout import Rollout, sumo_rollout
from ..rundir import write_result
from ..scene import Scene, SceneWorld, prepare_scene
from .adversary import Adversary
from .background import ReplayedBackground
from .selection import Selection, select_adversary
from .spec import StressScenario

REFERENCE_RADIUS = 100.0  # m: the realism reference is the nominal traffic that starts this close to the ego


def select(scn: StressScenario, scene: Scene, rollout: Rollout) -> Selection:
    """The adversary the rule picks on the rollout's first frame (the ego just inserted, before any planner)."""
    if rollout.log is None:  # no gap for the ego in this seed's traffic: the scene is skipped
        return Selection(scn.adversary.rule, None, rollout.reason or "the ego could not be inserted", {})
    return choose(scn, rollout.snapshot(), scene)


def choose(scn: StressScenario, states, scene: Scene) -> Selection:
    a = scn.adversary
    return select_adversary(a.rule, states, scene.ego_id, scene.lanemap, scene.route_lanes, ahead=a.ahead,
                            behind=a.behind, room=a.room, min_gap=a.min_gap, max_gap=a.max_gap, horizon=a.horizon)


def agents_factory(scn: StressScenario, vehicle: str | None, recording: RunLog | None,
                   plan_timeout: float = DEFAULT_PLAN_TIMEOUT_S, crossing: tuple[float, float] | None = None):
    """What the run set-up calls to add the adversary (when `vehicle`; `plan_timeout` s per model call;
    `crossing`: an intersection adversary's conflict point, released once the ego is past it) and, in replay
    mode, the replayed background beside the ego (a fresh guidance spec per run: energies keep trigger state).
    The adversary's model draws from its own random stream (PlannerContext.for_role), not the ego's."""
    a = scn.adversary

    def make(session, stage: Stage, context: PlannerContext, builder) -> tuple:
        agents: list = []
        if vehicle is not None:
            model = GuidedDiffusionPlanner(a.weights or shipped_weights(a.decoder), a.decoder,
                                           guidance=scn.guidance_spec())
            agents.append(Adversary(session, stage.lanemap, vehicle, stage.ego.id, model, context.for_role(ADVERSARY_ROLE),
                                    builder, a.replan_every, plan_timeout, a.lane_bound, crossing, a.hand_over_s))
        if recording is not None:
            adversary = agents[0] if agents else None
            agents.append(ReplayedBackground(session, recording,
                                             skip=lambda vid: adversary is not None and adversary.vehicle_id == vid))
        return tuple(agents)

    return make


def stress_metrics(out: RunOutcome, nominal: RunLog | None = None) -> dict:
    """The table's columns for one run, beside the nuPlan score already in result.json; with the No-Adv
    run's log (`nominal`), the adversary's realism (scenarios.metrics.realism): over its controlled window,
    against nominal SUMO driving near the ego (`realism`, the headline) and on the whole network
    (`realism_network`), its own nominal track left out of both, each with its noise floor."""
    row = run_columns(out.result["metrics"])
    log = out.log
    release = [e for e in out.result["events"] if e["kind"] == "adversary_release"]
    adv = adversary_collisions(log, int(round(release[0]["t"] / log.dt)) if release else None)
    if adv.adversary is not None:
        row["adversary_at_fault"] = adv.at_fault
        row["adversary_collisions"] = adv.to_dict()
        if nominal is not None:
            row.update(realism_columns(log, nominal))
        faults = [e for e in out.result["events"] if e["kind"] in ("adversary_fault", "adversary_timeout")]
        row["adversary_faults"] = len(faults)
    return row


def run_columns(metrics: dict) -> dict:
    """Score, TTC verdict, at-fault and comfort of one run's result.json metrics."""
    ttc = metrics["metrics"]["ttc"]
    row = {"score": 100.0 * metrics["score"], "ttc_in_bound": float(ttc["value"]) >= 1.0,
           "ego_at_fault": len(metrics["at_fault_collisions"]) > 0,
           "comfortable": float(metrics["weighted"]["comfort"]) >= 1.0, "collided": len(metrics["collisions"]) > 0}
    row["multipliers"] = dict(metrics["multipliers"])  # what zeroed a run, for breakdowns
    row["at_fault_types"] = [c["type"] for c in metrics["at_fault_collisions"]]
    red = metrics.get("red_light") or {}
    if red.get("evaluated"):  # only where the network has lights (and the result is new enough to say)
        row["red_light"] = int(red["violations"]) > 0
    return row


def realism_columns(log: RunLog, nominal: RunLog) -> dict:
    """The adversary's realism against both references, their floors and the controlled seconds they rest on."""
    window = controlled_window(log)
    frames = 0 if window is None else window[1] - window[0]
    vid = [str(v) for v in log.agent_ids[log.role == ROLE_ADVERSARY]]
    hist = adversary_histograms(log)
    local = reference_histograms([nominal], radius=REFERENCE_RADIUS, exclude=vid)
    network = reference_histograms([nominal], exclude=vid)
    return {"controlled_s": round(frames * log.dt, 3),
            "realism": realism_deviation(hist, local), "realism_network": realism_deviation(hist, network),
            "realism_floor": realism_floor(nominal, frames, radius=REFERENCE_RADIUS),
            "realism_floor_network": realism_floor(nominal, frames),
            "realism_hist": {"adversary": _lists(hist), "reference": _lists(local), "network": _lists(network)}}


def _lists(hist: dict[str, np.ndarray]) -> dict[str, list]:
    return {k: v.tolist() for k, v in hist.items()}


def planner_label(planner: str, guidance: str | None) -> str:
    """How the table names a planner: a guided ego carries its guidance file's stem."""
    return planner if not guidance else f"{planner}+{Path(guidance).stem}"


def run_scene(scn: StressScenario, planner: str | PlannerRef, out: str | Path, rollout: Rollout | None = None,
              progress: bool = False, guidance: str | None = None, plan_timeout: float = DEFAULT_PLAN_TIMEOUT_S,
              adversary_timeout: float = DEFAULT_PLAN_TIMEOUT_S) -> dict:
    """No-Adv and Adv runs of one planner in one scene, into OUT/no-adv and OUT/adv; returns the job's record.

    `rollout`: the scene's nominal rollout (the batch engine computes it once per scene; computed here
    when not given). `guidance`: a [guidance] TOML for the ego planner (diffusion planners).
    `plan_timeout`, `adversary_timeout`: seconds each call into the ego planner, into the adversary's model
    may take (sumo_bridge.guard).
    """
    scene = prepare_scene(scn.scene)  # once per job: both runs and the selection share it
    rollout = rollout if rollout is not None else sumo_rollout(scene)
    sel = select(scn, scene, rollout)
    label = planner_label(planner.spec if isinstance(planner, PlannerRef) else planner, guidance)
    record = {"scenario": scn.name, "kind": scn.kind, "seed": scn.scene.seed, "planner": label,
              "selection": sel.to_dict()}
    if sel.vehicle is None:
        record["skipped"] = sel.reason
        return record
    base = {"stress": {"scenario": scn.to_dict(), "selection": record["selection"], "background": scn.background}}
    recording = rollout.log if scn.background == "replay" else None
    world = SceneWorld(scene, rollout)
    crossing = sel.details.get("crossing") if sel.rule == "intersection" else None

    def setup(agents) -> RunSetup:
        return RunSetup(world, planner, guidance, agents, plan_timeout, progress=progress)

    nominal = run(setup(agents_factory(scn, None, recording)), out, name="no-adv", stamp=False,
                  extra={**base, "mode": "no-adv"})
    record["no_adv"] = {"run": nominal.run_dir.name, **stress_metrics(nominal)}
    adv = run(setup(agents_factory(scn, sel.vehicle, recording, adversary_timeout, crossing)), out, name="adv",
              stamp=False, extra={**base, "mode": "adv"})
    record["adv"] = {"run": adv.run_dir.name, **stress_metrics(adv, nominal.log)}
    record["versions"] = adv.result["versions"]
    adv.result["stress"]["metrics"] = record["adv"]
    write_result(adv.run_dir, adv.result)
    return record
