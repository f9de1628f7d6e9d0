"""Pinned numbers of one short stress scene (DiT ego, DiT adversary, exact sampler, fixed seed).

Refactors of the engine, the controlled vehicles, the observation or the geometry must not change a
result: these values were recorded before them. A change here is allowed only where it fixes a bug,
and that fix then has a test of its own.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planners.diffusion.runtime import RUNTIME_ENV
from scenarios.stress.runner import run_scene
from scenarios.stress.spec import load_scenario
from sumo_bridge.runlog import ROLE_ADVERSARY, RunLog

PINNED = {
    # the No-Adv values are those pinned before each role got its own random stream (PlannerContext.for_role);
    # the Adv values moved with it on purpose: the adversary no longer draws the ego's initial noise (was Adv
    # score 99.92629398041201, adv_end [559.782477735029, -7.379882695350935, 28.57960132101267], adv_plan_sum
    # 1035068.5803876119); with the adversary on the ego's seed this code gives the values pinned before it
    "no_adv_score": 99.92929649171487, "adv_score": 99.92709693667727,
    "ego_end": [543.9772911961908, -5.2224619839701845, 24.96724331120789],
    "adv_end": [559.3854663936849, -7.394928390199952, 28.166823232919214],
    "noadv_ego_end": [543.980576393688, -5.23195761698474],
    # the plan sums changed once, by the one plan layout of the run log (box centres from t = 0; the ego's were
    # rear-axle, the adversary's lacked t = 0); see test_closed_loop.test_run_directory_contents and
    # test_stress.test_cut_in_moves_the_adversary_into_the_ego_lane
    "adv_plan_sum": 1032369.0197741935, "ego_plan_sum": 994902.9650944492, "bg_sum": 2672955.8122743336,
}


@pytest.mark.slow
def test_a_short_stress_scene_gives_the_pinned_numbers(tmp_path, monkeypatch):
    # the models on torch: ONNX Runtime's float rounding differs (~3e-7 relative), test_runtime.py compares the two
    monkeypatch.setenv(RUNTIME_ENV, "torch")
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
    # torch's CPU kernels round differently on another CPU: on an AMD EPYC host every value moved by float rounding
    # only (positions <= 1.0e-5 m, plan sums 3.5e-8 relative, the Adv score 4.9e-6), the same at the commit before
    # the change under test; a refactor that changes behaviour moves them by millimetres or more
    for key, value in PINNED.items():
        np.testing.assert_allclose(got[key], value, rtol=2e-7, atol=1e-4, err_msg=key)
