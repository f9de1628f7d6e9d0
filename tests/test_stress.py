"""The stress bench end to end: real SUMO, the shipped DiT as adversary, guided by DPS."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from networks.lanemap import LaneMap
from scenarios.rollout import sumo_rollout
from scenarios.scene import prepare_scene
from scenarios.stress.runner import run_scene, select
from scenarios.stress.spec import load_scenario
from sumo_bridge.runlog import ROLE_ADVERSARY, RunLog
from sumo_bridge_cli.main import main

pytestmark = pytest.mark.slow  # SUMO scenes, diffusion sampling or training: -m 'not slow' skips them


def _adv_log(out, record) -> tuple[RunLog, dict]:
    run = out / record["adv"]["run"]
    return RunLog.load(run / "runlog.npz"), json.loads((run / "result.json").read_text())


@pytest.fixture(scope="module")
def cut_in(tmp_path_factory):
    """A cut-in against the constant-speed keep-lane ego on the straight 3-lane highway."""
    out = tmp_path_factory.mktemp("cutin")
    scn = load_scenario("cut-in-straight").with_duration(8.0)
    record = run_scene(scn, "keep-lane", out)
    return out, scn, record


def test_cut_in_moves_the_adversary_into_the_ego_lane(cut_in):
    out, scn, record = cut_in
    assert record["selection"]["vehicle"] is not None
    log, result = _adv_log(out, record)
    lm = LaneMap.from_net(result["config"]["net_path"])
    a = int(np.flatnonzero(log.role == ROLE_ADVERSARY)[0])
    e = log.ego_index
    ego_lane = lm.match(np.array([[log.x[0, e], log.y[0, e]]]), np.array([log.heading[0, e]]))
    ok = np.isfinite(log.x[:, a])
    _, d = lm.frenet(np.stack([log.x[ok, a], log.y[ok, a]], 1), np.repeat(ego_lane, ok.sum()))
    assert abs(d[0]) > 2.5  # it starts in the neighbour lane
    assert np.nanmin(np.abs(d)) < 0.6  # and ends up on the ego lane's centreline
    kinds = [ev["kind"] for ev in result["events"]]
    assert "adversary_takeover" in kinds
    assert log.extras["adv_plan"].shape[:2] == (log.num_steps, 81)
    k = int(round(next(ev["t"] for ev in result["events"] if ev["kind"] == "adversary_takeover") / log.dt))
    # the run log's plan layout: box centres from t = 0, row 0 the adversary's pose when it planned
    np.testing.assert_allclose(log.extras["adv_plan"][k, 0, :2], [log.x[k, a], log.y[k, a]], atol=1e-6)
    adv = record["adv"]
    assert np.isfinite(adv["realism"]["mean"]) and np.isfinite(adv["realism_network"]["mean"])
    window = [ev["t"] for ev in result["events"] if ev["kind"] in ("adversary_takeover", "adversary_release")]
    end = window[1] if len(window) > 1 else log.num_steps * log.dt
    assert adv["controlled_s"] == pytest.approx(end - window[0], abs=1e-6)  # realism rests on the model's frames
    assert adv["realism_floor"]["vehicles"] > 0 and np.isfinite(adv["realism_floor"]["mean"])
    assert set(adv["realism_hist"]) == {"adversary", "reference", "network"}


def test_no_adv_run_has_no_adversary(cut_in):
    out, _, record = cut_in
    log = RunLog.load(out / record["no_adv"]["run"] / "runlog.npz")
    assert not (log.role == ROLE_ADVERSARY).any()
    assert "adv_plan" not in log.extras


def test_same_seed_same_result(tmp_path):
    scn = load_scenario("combined-straight").with_duration(1.5)
    a = run_scene(scn, "idm", tmp_path / "a")
    b = run_scene(scn, "idm", tmp_path / "b")
    assert a["selection"] == b["selection"]
    la, _ = _adv_log(tmp_path / "a", a)
    lb, _ = _adv_log(tmp_path / "b", b)
    np.testing.assert_array_equal(la.x, lb.x)
    np.testing.assert_array_equal(la.extras["adv_plan"], lb.extras["adv_plan"])
    assert a["adv"]["score"] == b["adv"]["score"]


def test_selection_is_made_before_the_planner_and_skips_without_candidate():
    scn = load_scenario("lead-brake-straight").with_duration(0.5)
    scene = prepare_scene(scn.scene)
    sel = select(scn, scene, sumo_rollout(scene))
    assert sel.vehicle is not None and sel.rule == "lead_brake"
    empty = dataclasses.replace(scn, scene=dataclasses.replace(scn.scene, density=0.0))
    scene = prepare_scene(empty.scene)
    none = select(empty, scene, sumo_rollout(scene))
    assert none.vehicle is None and none.reason


def test_stress_cli_writes_the_table_and_resumes(tmp_path, capsys):
    args = ["stress", "--planner", "idm", "--scenarios", "lead-brake-straight", "--duration", "2",
            "--workers", "1", "-o", str(tmp_path), "--quiet"]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "No-Adv" in text and "Adv" in text and "idm" in text
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["all"]["idm"]["scenes"] == 1
    assert "pooled" in text and np.isfinite(summary["all"]["idm"]["adv"]["realism_pooled"]["mean"])
    assert "realism (floor)" in text and "ctrl s" in text
    assert (tmp_path / "results.sqlite").is_file() and not (tmp_path / "stress.jsonl").exists()
    runs = sorted(p.name for p in (tmp_path / "runs").iterdir())
    assert main(args) == 0  # resumed: nothing runs again
    assert "1 already in the store, 0 done" in capsys.readouterr().out
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == runs


def test_stress_cli_refuses_an_old_output_directory(tmp_path, capsys):
    (tmp_path / "stress.jsonl").write_text("{}\n")
    assert main(["stress", "--planner", "idm", "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "stress.jsonl" in err and "-o" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("bad, message", [
    ('[scene]\nnetwork = "highway-3lane"\nwarp = 9\n', "warp"),
    ("this is = not toml [", "TOML"),
])
def test_stress_cli_bad_scenario_file_exits_2(tmp_path, capsys, bad, message):
    path = tmp_path / "bad.toml"
    path.write_text(bad)
    assert main(["stress", "--scenarios", str(path), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_stress_cli_unknown_scenario_and_planner(tmp_path, capsys):
    assert main(["stress", "--scenarios", "no-such-scene", "-o", str(tmp_path)]) == 2
    assert "no-such-scene" in capsys.readouterr().err
    assert main(["stress", "--planner", "nope", "-o", str(tmp_path)]) == 2


def test_replay_background_ignores_the_adversary(tmp_path):
    """Non-reactive mode: background vehicles hold their recorded poses whatever the ego and adversary do."""
    scn = load_scenario("combined-straight-replay").with_duration(4.0)
    rec = run_scene(scn, "idm", tmp_path)
    no = RunLog.load(tmp_path / rec["no_adv"]["run"] / "runlog.npz")
    adv = RunLog.load(tmp_path / rec["adv"]["run"] / "runlog.npz")
    common = [v for v in adv.agent_ids if v in set(no.agent_ids) and v not in ("ego", rec["selection"]["vehicle"])]
    assert len(common) > 20
    i = [list(no.agent_ids).index(v) for v in common]
    j = [list(adv.agent_ids).index(v) for v in common]
    T = min(no.num_steps, adv.num_steps)
    both = np.isfinite(no.x[:T, i]) & np.isfinite(adv.x[:T, j])
    np.testing.assert_allclose(no.x[:T, i][both], adv.x[:T, j][both], atol=0.05)


def test_intersection_adversary_goes_back_to_sumo_once_the_ego_is_past_the_crossing(tmp_path):
    """nuPlan intersection, seed 18: the IDM ego crosses first. Still driven by the model after that, the red-runner
    crossed behind it into the car beside the ego's lane; SUMO takes it back once the ego is past
    a conflict point the adversary has not reached."""
    rec = run_scene(load_scenario("intersection-nuplan").with_seed(18).with_duration(13.0), "idm", tmp_path)
    log, result = _adv_log(tmp_path, rec)
    release = [e for e in result["events"] if e["kind"] == "adversary_release"]
    assert [e["reason"] for e in release] == ["the ego is past the crossing"]
    k = int(round(release[0]["t"] / log.dt))
    e = list(log.agent_ids).index("ego")
    a = int(np.flatnonzero(log.role == ROLE_ADVERSARY)[0])
    cx, cy = rec["selection"]["details"]["crossing"]
    def ahead(j, i=e):  # the crossing's distance ahead of vehicle i's centre at frame j
        return (cx - log.x[j, i]) * np.cos(log.heading[j, i]) + (cy - log.y[j, i]) * np.sin(log.heading[j, i])
    margin = 0.5 * (log.length[e] + log.length[a])
    assert ahead(k - 1) >= -margin > ahead(k)  # released the step the ego's rear cleared the conflict point
    assert ahead(k, a) > 0  # which the adversary had not reached
    assert np.isnan(log.extras["adv_plan"][k:]).all() and np.isfinite(log.x[k:, a]).all()  # SUMO drives it on
    assert not rec["adv"]["adversary_at_fault"]


def test_a_dying_worker_is_recorded_and_the_batch_goes_on(tmp_path):
    from scenarios.batch import BatchOptions, ResultStore, parse_grid, run_batch

    grid = parse_grid({"grid": {"scenarios": ["lead-brake-straight"], "duration": 1.0,
                                "planners": ["tests.faulty_planners:KillsItsProcess", "idm"]}}, tmp_path / "g.toml")
    summary = run_batch(grid, BatchOptions(out=tmp_path / "out", workers=2, quiet=True))
    assert (summary.done, summary.failed, summary.rollouts) == (1, 1, 1)
    with ResultStore(tmp_path / "out") as store:
        rows = {r["planner"]: r for r in store.rows()}
    assert rows["tests.faulty_planners:KillsItsProcess"]["error_kind"] == "worker"
    assert rows["idm"]["status"] == "done" and rows["idm"]["summary"]["record"]["adv"]


def test_adversary_goes_back_to_sumo_once_the_ego_hits_it(tmp_path):
    """The keep-lane ego drives into the braking adversary; from that frame SUMO drives the adversary
    again (no more plans), so it cannot wander off into a bystander with the ego inside its box."""
    rec = run_scene(load_scenario("combined-straight").with_duration(9.0), "keep-lane", tmp_path)
    log, result = _adv_log(tmp_path, rec)
    hits = [c for c in rec["adv"]["adversary_collisions"]["collisions"] if c["role"] == "ego"]
    assert hits, "the constant-speed ego should run into the braking adversary"
    release = [e for e in result["events"] if e["kind"] == "adversary_release"]
    assert len(release) == 1 and release[0]["reason"] == "collided with the ego"
    k = int(round(release[0]["t"] / log.dt))
    assert k == hits[0]["frame"]
    plans = log.extras["adv_plan"]
    assert np.isfinite(plans[k - 1]).any() and np.isnan(plans[k:]).all()
    a = int(np.flatnonzero(log.role == ROLE_ADVERSARY)[0])
    assert np.isfinite(log.x[k:, a]).all() and log.x[-1, a] != log.x[k, a]  # still there, moving, by SUMO
