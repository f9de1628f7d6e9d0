"""Pinned numbers of one short stress scene (DiT ego, DiT adversary, exact sampler, fixed seed).

Refactors of the engine, the controlled vehicles, the observation or the geometry must not change a
result: these values were recorded before them. A change here is allowed only where it fixes a bug,
and that fix then has a test of its own.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from scenarios.stress.runner import run_scene
from scenarios.stress.spec import load_scenario
from sumo_bridge.runlog import ROLE_ADVERSARY, RunLog

PINNED = {
    "no_adv_score": 98.26666267115615, "adv_score": 97.85028257629065,
    "ego_end": [540.8754159430762, -5.205149200885563, 22.426370114714178],
    "adv_end": [561.2214263580481, -7.3762100939912525, 30.065016884004347],
    "noadv_ego_end": [541.4973102908755, -5.184640468655423],
    # the plan sums changed once, by the one plan layout of the run log (box centres from t = 0; the ego's were
    # rear-axle, the adversary's lacked t = 0): 974295.4789232935 and 1034169.1719577599 before; see
    # test_closed_loop.test_run_directory_contents and test_stress.test_cut_in_moves_the_adversary_into_the_ego_lane
    "adv_plan_sum": 1044624.4435178235, "ego_plan_sum": 976651.8298913836, "bg_sum": 2672939.486087675,
}


@pytest.mark.slow
def test_a_short_stress_scene_gives_the_pinned_numbers(tmp_path):
    scn = load_scenario("combined-straight").with_duration(2.0)
    # the reference sampler: the fast path (the default) has its own agreement tests (test_guidance_fast.py)
    scn = dataclasses.replace(scn, guidance={**scn.guidance, "dps": {**scn.guidance.get("dps", {}), "exact": True}})
    rec = run_scene(scn, "diffusion-dit", tmp_path)
    adv, no = RunLog.load(tmp_path / "adv" / "runlog.npz"), RunLog.load(tmp_path / "no-adv" / "runlog.npz")
    a, e = int(np.flatnonzero(adv.role == ROLE_ADVERSARY)[0]), adv.ego_index
    got = {"no_adv_score": rec["no_adv"]["score"], "adv_score": rec["adv"]["score"],
           "ego_end": [adv.x[-1, e], adv.y[-1, e], adv.speed[-1, e]],
           "adv_end": [adv.x[-1, a], adv.y[-1, a], adv.speed[-1, a]],
           "noadv_ego_end": [no.x[-1, no.ego_index], no.y[-1, no.ego_index]],
           "adv_plan_sum": np.nansum(adv.extras["adv_plan"]), "ego_plan_sum": np.nansum(adv.ego_plan),
           "bg_sum": np.nansum(adv.x) + np.nansum(adv.y)}
    for key, value in PINNED.items():
        np.testing.assert_allclose(got[key], value, rtol=0, atol=1e-6, err_msg=key)
