"""One stress scene: pick the adversary, then run the ego planner without it (No-Adv) and with it (Adv).

The adversary is chosen on the scene's first closed-loop frame, before the planner has acted, by the
scenario's fixed geometric rule (scenarios.stress.mining), so the choice is identical for every
planner and for both runs; a scene without a candidate is skipped with the rule's reason.
"""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from planners.diffusion.planner import shipped_weights
from planners.guidance.planner import GuidedDiffusionPlanner
from sumo_bridge.planner import PlannerContext
from sumo_bridge.runlog import RunLog

from ..metrics import adversary_collisions, adversary_histograms, realism_deviation, reference_histograms
from ..rundir import write_result
from ..runner import RunOutcome, run_nominal
from ..scene import EGO_ID, Scene, insert_ego, prepare_scene, start_session, write_demand
from .adversary import Adversary
from .background import ReplayedBackground, record_nominal
from .mining import Selection, select_adversary
from .spec import StressScenario

REFERENCE_RADIUS = 100.0  # m: the realism reference is the nominal traffic that starts this close to the ego


def probe(scn: StressScenario) -> Selection:
    """The adversary the rule picks on the first frame of the scene (the ego just inserted)."""
    scene = prepare_scene(scn.scene)
    with tempfile.TemporaryDirectory() as tmp:
        session = start_session(scene, write_demand(scene, Path(tmp) / "routes.rou.xml"))
        try:
            insert_ego(session, scene, external=True)
            states = session.read_states()
        except RuntimeError as err:  # no gap for the ego in this seed's traffic: the scene is skipped
            return Selection(scn.adversary.rule, None, str(err), {})
        finally:
            session.close()
    return choose(scn, states, scene)


def choose(scn: StressScenario, states, scene: Scene) -> Selection:
    a = scn.adversary
    return select_adversary(a.rule, states, EGO_ID, scene.lanemap, scene.route_lanes, ahead=a.ahead,
                            behind=a.behind, room=a.room, min_gap=a.min_gap, max_gap=a.max_gap, horizon=a.horizon)


def agents_factory(scn: StressScenario, vehicle: str | None, recording: RunLog | None):
    """What run_nominal calls to add the adversary (when `vehicle`) and, in replay mode, the replayed
    background beside the ego (a fresh guidance spec per run: energies keep trigger state)."""
    a = scn.adversary

    def make(session, scene: Scene, context: PlannerContext) -> tuple:
        agents: list = []
        if vehicle is not None:
            model = GuidedDiffusionPlanner(a.weights or shipped_weights(a.decoder), a.decoder,
                                           guidance=scn.guidance_spec())
            agents.append(Adversary(session, scene.lanemap, vehicle, EGO_ID, model, context, a.replan_every))
        if recording is not None:
            adversary = agents[0] if agents else None
            agents.append(ReplayedBackground(session, recording,
                                             skip=lambda vid: adversary is not None and adversary.vehicle_id == vid))
        return tuple(agents)

    return make


def stress_metrics(out: RunOutcome, reference: dict[str, np.ndarray] | None,
                   network: dict[str, np.ndarray] | None = None) -> dict:
    """The table's columns for one run, beside the nuPlan score already in result.json; the adversary's
    realism against `reference` (and, as `realism_network`, against `network`) when given."""
    m = out.result["metrics"]
    log = out.log
    ttc = m["metrics"]["ttc"]
    row = {"score": 100.0 * m["score"], "ttc_in_bound": float(ttc["value"]) >= 1.0,
           "ego_at_fault": len(m["at_fault_collisions"]) > 0, "comfortable": float(m["weighted"]["comfort"]) >= 1.0,
           "collided": len(m["collisions"]) > 0}
    release = [e for e in out.result["events"] if e["kind"] == "adversary_release"]
    adv = adversary_collisions(log, int(round(release[0]["t"] / log.dt)) if release else None)
    if adv.adversary is not None:
        row["adversary_at_fault"] = adv.at_fault
        row["adversary_collisions"] = adv.to_dict()
        if reference is not None:
            hist = adversary_histograms(log)
            row["realism"] = realism_deviation(hist, reference)
            row["realism_hist"] = {"adversary": {k: v.tolist() for k, v in hist.items()},
                                   "reference": {k: v.tolist() for k, v in reference.items()}}
            if network is not None:
                row["realism_network"] = realism_deviation(hist, network)
        faults = [e for e in out.result["events"] if e["kind"] == "adversary_fault"]
        row["adversary_faults"] = len(faults)
    return row


def planner_label(planner: str, guidance: str | None) -> str:
    """How the table names a planner: a guided ego carries its guidance file's stem."""
    return planner if not guidance else f"{planner}+{Path(guidance).stem}"


def run_scene(scn: StressScenario, planner: str, out: str | Path, progress: bool = False,
              selection: Selection | None = None, guidance: str | None = None) -> dict:
    """No-Adv and Adv runs of one planner in one scene; returns the record the suite stores.

    `guidance`: a [guidance] TOML for the ego planner (diffusion planners), as `sumo-bridge run` takes.
    """
    sel = selection or probe(scn)
    label = planner_label(planner, guidance)
    record = {"scenario": scn.name, "kind": scn.kind, "seed": scn.scene.seed, "planner": label,
              "selection": {"vehicle": sel.vehicle, "reason": sel.reason, "details": sel.details}}
    if sel.vehicle is None:
        record["skipped"] = sel.reason
        return record
    tag = f"{scn.name}-s{scn.scene.seed}-{label.replace(':', '-').replace('/', '-')}"
    base = {"stress": {"scenario": scn.to_dict(), "selection": record["selection"], "background": scn.background}}
    recording = record_nominal(prepare_scene(scn.scene)) if scn.background == "replay" else None
    nominal = run_nominal(scn.scene, planner, out, progress=progress, name=f"{tag}-noadv", guidance=guidance,
                          agents=agents_factory(scn, None, recording), extra={**base, "mode": "no-adv"})
    # nominal SUMO driving on the same stretch of road (the model's view of the ego); the whole network's too
    reference = reference_histograms([nominal.log], radius=REFERENCE_RADIUS)
    network = reference_histograms([nominal.log])
    record["no_adv"] = {"run": nominal.run_dir.name, **stress_metrics(nominal, None)}
    adv = run_nominal(scn.scene, planner, out, progress=progress, name=f"{tag}-adv", guidance=guidance,
                      agents=agents_factory(scn, sel.vehicle, recording), extra={**base, "mode": "adv"})
    record["adv"] = {"run": adv.run_dir.name, **stress_metrics(adv, reference, network)}
    adv.result["stress"]["metrics"] = record["adv"]
    write_result(adv.run_dir, adv.result)
    return record
