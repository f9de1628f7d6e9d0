"""Batches end to end on the local process pool (real SUMO): runs, failures, resume, report."""
from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd
import pytest

from scenarios.batch import BatchOptions, ResultStore, load_grid, run_batch
from scenarios.batch.report import build_report

pytestmark = pytest.mark.slow  # SUMO scenes, diffusion sampling or training: -m 'not slow' skips them

TINY = """
name = "tiny"
[grid]
traffic_models = ["idm", "krauss"]
seeds = 2
duration = 4
"""


def write(tmp_path: Path, text: str, name: str = "grid.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def tiny_batch(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("tiny")
    grid = load_grid(write(tmp, TINY))
    out = tmp / "out"
    summary = run_batch(grid, BatchOptions(out=out, workers=2, quiet=True))
    return grid, out, summary


def test_local_pool_runs_every_cell_once(tiny_batch):
    grid, out, summary = tiny_batch
    assert (summary.total, summary.done, summary.failed, summary.skipped) == (4, 4, 0, 0)
    with ResultStore(out) as store:
        rows = store.rows()
    assert len(rows) == 4 and {r["status"] for r in rows} == {"done"}
    assert {(r["traffic_model"], r["seed"]) for r in rows} == {("idm", 0), ("idm", 1), ("krauss", 0), ("krauss", 1)}
    assert len({r["worker"] for r in rows}) >= 1
    for r in rows:
        run_dir = out / r["run_dir"]
        result = json.loads((run_dir / "result.json").read_text())
        assert result["config"]["scenario"]["traffic_model"] == r["traffic_model"]
        assert (out / r["fcd_path"]).is_file() and (out / r["log_path"]).is_file()
        assert r["summary"]["score"] == pytest.approx(result["metrics"]["score"])
        assert r["config"]["params"]["duration"] == 4.0


def test_second_call_redoes_nothing(tiny_batch):
    grid, out, _ = tiny_batch
    with ResultStore(out) as store:
        before = {r["config_hash"]: r["finished_at"] for r in store.rows()}
    again = run_batch(grid, BatchOptions(out=out, workers=2, quiet=True))
    assert (again.skipped, again.done, again.failed) == (4, 0, 0)
    with ResultStore(out) as store:
        assert {r["config_hash"]: r["finished_at"] for r in store.rows()} == before


def test_report_is_recomputed_from_the_store(tiny_batch, tmp_path):
    _, out, _ = tiny_batch
    report = build_report(out, tmp_path / "report")
    assert report.runs == 4 and report.done == 4 and "traffic_model" in report.factors
    table = pd.read_csv(tmp_path / "report" / "by_traffic_model.csv")
    runs = pd.read_parquet(tmp_path / "report" / "runs.parquet")
    assert len(runs) == 4 and len(pd.read_csv(tmp_path / "report" / "runs.csv")) == 4
    for _, row in table.iterrows():  # the mean is the mean of the runs' own result.json scores
        scores = [json.loads(Path(p).read_text())["metrics"]["score"]
                  for p in runs.loc[runs["traffic_model"] == row["traffic_model"], "result_path"]]
        assert row["score_mean"] == pytest.approx(sum(scores) / len(scores))
        assert row["score_n"] == 2 and math.isfinite(row["score_ci95"])
    png = tmp_path / "report" / "score_by_traffic_model.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "report" / "summary.parquet").is_file()
    assert "by traffic_model" in report.text


FAILING = """
name = "failing"
[batch]
timeout_s = 12  # generous: an idm run of 2 s plus its expert must fit on a loaded machine
[grid]
planners = ["idm", "tests.test_batch_planners:CrashOnInit", "tests.test_batch_planners:CrashOnReset",
            "tests.test_batch_planners:Hangs"]
traffic_models = ["idm"]
duration = 2
"""


def test_failures_are_recorded_and_the_batch_goes_on(tmp_path):
    grid = load_grid(write(tmp_path, FAILING))
    # and a SUMO error: a vType value SUMO cannot parse (the grid checks names, SUMO checks values)
    bad_sumo = load_grid(write(tmp_path, TINY.replace('["idm", "krauss"]', '[{model = "idm", tau = "fast"}]')
                               .replace("seeds = 2", "seeds = 1"), "sumo.toml"))
    out = tmp_path / "out"
    summary = run_batch(grid, BatchOptions(out=out, workers=2, quiet=True))
    summary2 = run_batch(bad_sumo, BatchOptions(out=out, workers=1, quiet=True))
    assert (summary.done, summary.failed, summary2.failed) == (2, 2, 1)
    with ResultStore(out) as store:
        rows = {r["planner"] + "/" + r["traffic_model"]: r for r in store.rows()}
    kinds = {k: (r["status"], r["error_kind"]) for k, r in rows.items()}
    assert kinds == {
        "idm/idm": ("done", None),
        "tests.test_batch_planners:CrashOnInit/idm": ("failed", "planner"),
        "tests.test_batch_planners:CrashOnReset/idm": ("done", None),  # contained: the fallback drives
        "tests.test_batch_planners:Hangs/idm": ("failed", "timeout"),
        "idm/idm(tau=fast)": ("failed", "sumo"),
    }
    assert "weights missing" in rows["tests.test_batch_planners:CrashOnInit/idm"]["error"]
    assert "Traceback" in rows["tests.test_batch_planners:CrashOnInit/idm"]["detail"]
    reset = rows["tests.test_batch_planners:CrashOnReset/idm"]
    events = json.loads((out / reset["run_dir"] / "result.json").read_text())["events"]
    assert reset["summary"]["planner_faults"] == 1 and any(
        e["kind"] == "planner_fault" and e["phase"] == "reset" and "reset exploded" in e["error"] for e in events)
    assert not list((out / "runs").glob("*.partial-*"))
    # failed runs stay failed on a plain resume, and are run again with retry_failed
    assert run_batch(grid, BatchOptions(out=out, workers=2, quiet=True)).skipped == 4
    retry = run_batch(grid, BatchOptions(out=out, workers=2, quiet=True, retry_failed=True))
    assert (retry.skipped, retry.failed) == (2, 2)
    with ResultStore(out) as store:
        assert {r["attempts"] for r in store.rows() if r["status"] == "failed" and r["grid"] == "failing"} == {2}
