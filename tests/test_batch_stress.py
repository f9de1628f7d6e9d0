"""Stress scenes as batch scenarios: one engine, one store, scene rollouts once per key (real SUMO, IDM ego)."""
from __future__ import annotations

import json
import tempfile
from pathlib import Path

import pytest

from networks.errors import UserError

from scenarios.batch import BatchOptions, ResultStore, load_grid, plan, run_batch
from scenarios.metrics import METRICS_VERSION
from scenarios.rollout import sumo_rollout
from scenarios.scene import insert_ego, prepare_scene, start_session, write_demand
from scenarios.stress.runner import choose, select
from scenarios.stress.spec import library_names, load_scenario
from scenarios.stress.table import load_records
from sumo_bridge_cli.main import main

pytestmark = pytest.mark.slow  # SUMO scenes, diffusion sampling or training: -m 'not slow' skips them

EMPTY_SCENE = """
name = "empty-lead"
[scene]
network = "highway-3lane"
density = 0.0
[adversary]
rule = "lead_brake"
[guidance]
sampler = "dps"
[[guidance.energy]]
type = "braking"
"""

GRID = """
name = "mixed"
[grid]
scenarios = ["nominal", "lead-brake-straight", "combined-straight", "scenes/*.toml"]
planners = ["idm"]
seeds = 1
duration = 0.5
"""


def _grid(tmp: Path, text: str = GRID, name: str = "grid.toml") -> Path:
    (tmp / "scenes").mkdir(exist_ok=True)
    (tmp / "scenes" / "empty-lead.toml").write_text(EMPTY_SCENE)
    path = tmp / name
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mixed")
    grid = load_grid(_grid(tmp))
    summary = run_batch(grid, BatchOptions(out=tmp / "pool", workers=2, quiet=True))
    with ResultStore(tmp / "pool") as store:
        rows, scenes = store.rows(), store.scenes()
    return tmp, grid, summary, rows, scenes


def _comparable(summary: dict) -> dict:
    """A row's numbers without wall-clock timings."""
    record = summary.get("record")
    out = {k: v for k, v in summary.items() if not k.startswith(("ms.", "sim_wall")) and k != "record"}
    if record:
        out["record"] = {m: {k: v for k, v in record[m].items() if k != "run"} for m in ("no_adv", "adv") if m in record}
    return out


def test_mixed_grid_runs_every_job_once_with_a_skipped_row(mixed):
    tmp, grid, summary, rows, _ = mixed
    assert (summary.total, summary.done, summary.failed, summary.no_candidate) == (4, 4, 0, 1)
    by_scenario = {r["scenario"]: r for r in rows}
    assert set(by_scenario) == {"nominal", "lead-brake-straight", "combined-straight", "empty-lead"}
    skipped = by_scenario["empty-lead"]
    assert skipped["status"] == "skipped" and "no leader" in skipped["summary"]["skipped"]
    for name in ("lead-brake-straight", "combined-straight"):
        rec = by_scenario[name]["summary"]["record"]
        assert rec["selection"]["vehicle"] and {"no_adv", "adv"} <= set(rec)
        run_dir = tmp / "pool" / by_scenario[name]["run_dir"]
        assert (run_dir / "adv" / "runlog.npz").is_file() and (run_dir / "no-adv" / "result.json").is_file()
    assert all(r["versions"]["metrics"] == str(METRICS_VERSION) for r in rows)


def test_sumo_rollout_once_per_scene_key_across_workers_and_a_resume(mixed):
    tmp, grid, summary, rows, scenes = mixed
    keys = {p.scene_key for p in plan(grid)}
    assert summary.rollouts == len(keys) == 4 and set(scenes) == keys
    assert all(s["rollouts"] == 1 for s in scenes.values())
    # a resume with one more planner: new jobs in the same scenes, not one rollout more
    more = load_grid(_grid(tmp, GRID.replace('scenarios = ["nominal", "lead-brake-straight", "combined-straight", '
                                             '"scenes/*.toml"]', 'scenarios = ["nominal", "scenes/*.toml"]')
                                .replace('planners = ["idm"]', 'planners = ["idm", "keep-lane"]'), "more.toml"))
    again = run_batch(more, BatchOptions(out=tmp / "pool", workers=2, quiet=True))
    assert (again.skipped, again.done, again.rollouts) == (2, 2, 0)
    with ResultStore(tmp / "pool") as store:
        assert all(s["rollouts"] == 1 for s in store.scenes().values())


def test_same_hashes_and_metrics_on_local_ray(mixed):
    ray = pytest.importorskip("ray")
    tmp, grid, _, rows, _ = mixed
    summary = run_batch(grid, BatchOptions(out=tmp / "ray", engine="ray", workers=2, quiet=True))
    assert (summary.done, summary.failed, summary.rollouts) == (4, 0, 4)
    assert not ray.is_initialized()  # the instance the engine started is shut down
    assert all(Path(s["path"]).is_dir() for s in ResultStore(tmp / "ray").scenes().values())
    with ResultStore(tmp / "ray") as store:
        remote = {r["config_hash"]: r for r in store.rows()}
    assert set(remote) == {r["config_hash"] for r in rows}
    for r in rows:
        assert remote[r["config_hash"]]["status"] == r["status"]
        assert _comparable(remote[r["config_hash"]]["summary"]) == _comparable(r["summary"])
        run_dir = tmp / "ray" / remote[r["config_hash"]]["run_dir"]  # shipped back, written beside the store
        assert run_dir.parent == tmp / "ray" / "runs" and any(run_dir.rglob("result.json")) == (r["status"] == "done")


def test_ray_workers_that_cannot_start_are_one_error_before_any_run(mixed, monkeypatch):
    """A node without (a working) sumo-bridge: every worker's set-up fails; the batch stops with one line instead
    of recording every run as a worker crash."""
    ray = pytest.importorskip("ray")
    from scenarios.batch.ray_engine import RayEngine

    tmp, grid, *_ = mixed
    monkeypatch.setattr(RayEngine, "setup_hook", "no_such_module_here.preload")
    with pytest.raises(UserError, match="Ray workers cannot start sumo-bridge"):
        run_batch(grid, BatchOptions(out=tmp / "ray-broken", engine="ray", workers=1, quiet=True))
    assert not ray.is_initialized()
    with ResultStore(tmp / "ray-broken") as store:
        assert store.rows() == []  # nothing recorded as failed: a fixed install runs the whole batch


def test_report_prints_table_2_from_the_store(mixed, capsys):
    tmp, *_ = mixed
    assert main(["report", str(tmp / "pool"), "-o", str(tmp / "report")]) == 0
    text = capsys.readouterr().out
    assert "No-Adv" in text and "kind lead_brake" in text and "kind combined" in text
    assert "skipped (no candidate) 1" in text
    numbers = json.loads((tmp / "report" / "stress_summary.json").read_text())
    assert numbers["all"]["idm"]["scenes"] == 2
    records = load_records(tmp / "pool")
    assert {r["scenario"] for r in records} == {"lead-brake-straight", "combined-straight", "empty-lead"}


def _probe(scn):
    """How the stress bench chose the adversary before the shared rollout: its own session, the ego
    inserted and detached, one read."""
    scene = prepare_scene(scn.scene)
    with tempfile.TemporaryDirectory() as tmp:
        session = start_session(scene, write_demand(scene, Path(tmp) / "routes.rou.xml"))
        try:
            insert_ego(session, scene, external=True)
            states = session.read_states()
        finally:
            session.close()
    return choose(scn, states, scene)


@pytest.mark.parametrize("name", library_names())
def test_adversary_from_the_shared_rollout_equals_the_probe(name):
    for seed in range(5):
        scn = load_scenario(name).with_seed(seed).with_duration(0.1)
        scene = prepare_scene(scn.scene)
        assert select(scn, scene, sumo_rollout(scene)).to_dict() == _probe(scn).to_dict(), (name, seed)


def test_an_adversary_that_cannot_load_is_refused_before_any_job(tmp_path):
    """Inputs every job shares are checked once, before the store or a worker: a corrupt adversary checkpoint
    is one error naming it, not a failed job per scene."""
    (tmp_path / "broken.pt").write_bytes(b"not a checkpoint")
    scene = EMPTY_SCENE.replace('name = "empty-lead"', 'name = "broken-adversary"').replace(
        "density = 0.0", "density = 18.0\nego_start = 500.0").replace(
        'rule = "lead_brake"', 'rule = "lead_brake"\nweights = "broken.pt"')
    (tmp_path / "broken.toml").write_text(scene)
    grid = tmp_path / "grid.toml"
    grid.write_text('[grid]\nscenarios = ["broken.toml"]\nduration = 0.5\n')
    with pytest.raises(UserError, match="broken.pt"):
        run_batch(load_grid(grid), BatchOptions(out=tmp_path / "out", workers=1, quiet=True))
    assert not (tmp_path / "out" / "runs").exists() or not any((tmp_path / "out" / "runs").iterdir())


def test_a_network_factor_clamps_the_scene_start_with_a_warning():
    from scenarios.batch.registry import scene_of

    scn = load_scenario("combined-straight")
    params = {"ego_lane": 2, "ego_start": 9000.0, "duration": 1.0}
    scene = prepare_scene(scene_of(params, {"model": "idm", "overrides": {}}, "highway-2lane"))
    assert scene.ego_lane == 1 and scene.ego_pos < 2500.0
    text = " ".join(scene.warnings)
    assert "ego_lane 2" in text and "clamped to lane 1" in text and "ego_start 9000" in text
    assert not prepare_scene(scn.scene).warnings  # the library scenes fit their own networks


def test_rescore_reproduces_every_stored_number_and_replaces_stale_ones(mixed, tmp_path, capsys):
    """`report --rescore`: rows of an older metric version are scored again from their logs (no simulation);
    on logs the current code scored, it gives back exactly the stored numbers."""
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(mixed[0] / "pool", out)
    with ResultStore(out) as store:
        done = [r for r in store.rows() if r["status"] == "done"]
        before = {r["config_hash"]: json.dumps(r["summary"], sort_keys=True) for r in done}
        for r in done:  # stale rows: another metric version, numbers gone
            keep = {"record": r["summary"]["record"]} if "record" in r["summary"] else {}
            store.rescored(r["config_hash"], keep, {**r["versions"], "metrics": "1"})
    nominal = next(r for r in done if "stress_kind" not in r["factors"])
    result_path = out / nominal["run_dir"] / "result.json"
    result = json.loads(result_path.read_text())
    result["metrics"]["score"] = -1.0
    result_path.write_text(json.dumps(result))
    assert main(["report", str(out), "--rescore", "--quiet"]) == 0
    assert f"re-scored {len(done)} job(s) with metrics v{METRICS_VERSION}" in capsys.readouterr().out
    with ResultStore(out) as store:
        after = {r["config_hash"]: r for r in store.rows() if r["status"] == "done"}
    assert {h: json.dumps(r["summary"], sort_keys=True) for h, r in after.items()} == before
    assert all(r["versions"]["metrics"] == str(METRICS_VERSION) for r in after.values())
    assert json.loads(result_path.read_text())["metrics"]["score"] == nominal["summary"]["score"]
