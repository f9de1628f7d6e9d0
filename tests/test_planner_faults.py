"""Planner faults are contained everywhere: a planner that raises (SystemExit included) in reset() or plan(),
or never returns, gets the braking fallback and an event; the run always ends with its result.json."""
from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from sumo_bridge.guard import PlannerGuard
from sumo_bridge_cli.main import main

pytestmark = pytest.mark.slow  # SUMO scenes, diffusion sampling or training: -m 'not slow' skips them

FAULTY = "tests.faulty_planners"


def _run(tmp_path: Path, planner: str, *flags: str) -> dict:
    assert main(["run", "--duration", "2", "--quiet", "-o", str(tmp_path), "--planner", f"{FAULTY}:{planner}",
                 *flags]) == 0
    (result,) = tmp_path.glob("*/result.json")
    return json.loads(result.read_text())


def _events(result: dict, kind: str) -> list[dict]:
    return [e for e in result["events"] if e["kind"] == kind]


def test_a_plan_that_never_returns_times_out_once_and_the_run_finishes(tmp_path):
    tic = time.perf_counter()
    r = _run(tmp_path, "SleepsForever", "--plan-timeout", "0.3")
    wall = time.perf_counter() - tic
    (event,) = _events(r, "planner_timeout")  # one event, however many replans fell back after it
    assert event["t"] == pytest.approx(0.3) and event["budget_s"] == 0.3 and event["phase"] == "plan"
    assert r["planner_faults"] == 1 and r["end_reason"] == "duration" and r["duration_s"] >= 1.8
    assert r["config"]["plan_timeout_s"] == 0.3
    assert r["wall_time_s"] < 10.0 and wall < 20.0  # one 0.3 s wait, not one per replan, nor forever


def test_a_reset_that_raises_drives_the_fallback_all_run(tmp_path):
    from tests.faulty_planners import RaisesOnReset

    RaisesOnReset.plans = 0
    r = _run(tmp_path, "RaisesOnReset")
    (event,) = _events(r, "planner_fault")
    assert event == {"t": 0.0, "kind": "planner_fault", "phase": "reset", "error": "RuntimeError: no weights here"}
    assert r["planner_faults"] == 1 and r["end_reason"] == "duration"
    assert RaisesOnReset.plans == 0  # a planner whose reset failed is never asked to plan


def test_system_exit_in_plan_is_a_fault_not_the_end_of_the_run(tmp_path):
    r = _run(tmp_path, "ExitsInPlan")
    faults = _events(r, "planner_fault")
    assert faults and all(e["error"] == "SystemExit: 3" for e in faults)
    assert r["planner_faults"] == len(faults) == 18  # the 3rd to the 20th plan
    assert r["end_reason"] == "duration" and r["duration_s"] >= 1.8


@pytest.mark.parametrize("planner, phase", [("InterruptsInPlan", "plan"), ("InterruptsOnReset", "reset")])
def test_a_keyboard_interrupt_the_planner_raises_is_a_fault_not_a_ctrl_c(planner, phase, tmp_path):
    """Signals reach the main thread only: a KeyboardInterrupt out of the planner's own thread is its fault
    (a real Ctrl-C while the run waits on the planner: tests/test_interrupts.py)."""
    r = _run(tmp_path, planner)
    faults = _events(r, "planner_fault")
    assert faults and all(e["phase"] == phase and e["error"].startswith("KeyboardInterrupt") for e in faults)
    assert r["end_reason"] == "duration" and r["duration_s"] >= 1.8
    assert r["planner_faults"] == len(faults) == (18 if phase == "plan" else 1)


def test_run_timeout_ends_the_loop_and_scores_what_ran(tmp_path, capsys):
    r = _run(tmp_path, "Slow", "--duration", "5", "--timeout", "0.8")
    assert r["end_reason"] == "timeout" and 0.3 <= r["duration_s"] < 4.0
    (event,) = _events(r, "timeout")
    assert event["timeout_s"] == 0.8 and event["wall_s"] >= 0.8
    assert r["planner_faults"] == 0 and r["metrics"]["score"] is not None and r["config"]["timeout_s"] == 0.8
    out, err = capsys.readouterr()
    assert "score (x100)" in out and "--timeout of 0.8 s" in err


def test_the_batch_soft_timeout_still_interrupts_a_wait_on_the_planner():
    from scenarios.batch.worker import RunTimeout, soft_timeout

    guard = PlannerGuard(30.0, "stuck")
    tic = time.perf_counter()
    with pytest.raises(RunTimeout):
        with soft_timeout(0.3):
            guard.call(time.sleep, 60.0)
    assert time.perf_counter() - tic < 5.0
    guard.close()


def test_the_plan_budget_of_a_batch_job():
    from networks.errors import UserError
    from scenarios.batch import parse_grid

    def spec(batch: dict, scenario: str = "nominal"):
        grid = parse_grid({"batch": batch, "grid": {"scenarios": [scenario], "duration": 2.0}}, Path("g.toml"))
        return grid, grid.runs[0]

    grid, r = spec({})
    assert r.plan_timeout_s is None and r.plan_budget(grid.run_timeout(r)) == 30.0  # default job timeouts never cap it
    grid, r = spec({"timeout_s": 20})  # a short job timeout: each guarded model may time out once and the job finish
    assert r.plan_budget(grid.run_timeout(r)) == 10.0
    grid, r = spec({"timeout_s": 20}, "lead-brake-straight")  # ego in No-Adv and Adv, the adversary
    assert r.plan_budget(grid.run_timeout(r)) == r.plan_budget(20.0, default=True) == 5.0
    grid, r = spec({"plan_timeout_s": 0.5}, "lead-brake-straight")
    assert r.plan_budget(grid.run_timeout(r)) == 0.5 and r.plan_budget(grid.run_timeout(r), default=True) == 30.0
    for bad in (0, -1, float("inf"), float("nan"), True, "3"):
        with pytest.raises(UserError, match="plan_timeout_s"):
            spec({"plan_timeout_s": bad})
    # an explicit budget the job timeout cannot hold is refused (the driver asks before any worker starts)
    grid, r = spec({"plan_timeout_s": 6, "timeout_s": 20}, "lead-brake-straight")
    with pytest.raises(UserError, match="more than a quarter of the job timeout of lead-brake-straight 20 s"):
        r.plan_budget(grid.run_timeout(r))
    grid, r = spec({"plan_timeout_s": 10, "timeout_s": 20})
    assert r.plan_budget(grid.run_timeout(r)) == 10.0  # half of a nominal job's timeout: the bound itself


def test_a_run_timeout_bounds_the_default_plan_budget(tmp_path):
    """`run --timeout 2` with a planner that stops answering: each call gets half of it, not 30 s."""
    tic = time.perf_counter()
    r = _run(tmp_path, "SleepsForever", "--timeout", "2")
    (event,) = _events(r, "planner_timeout")
    assert event["budget_s"] == 1.0 and r["config"]["plan_timeout_s"] == 1.0
    assert time.perf_counter() - tic < 20.0


def test_a_sleeping_planner_in_a_batch_job_ends_as_a_done_job(tmp_path):
    """Through the batch engine (a worker process under its soft timeout) with the grid's plan budget.
    (`sumo-bridge stress --plan-timeout` builds the same [batch] key; a stress job takes ~20 s more here.)"""
    grid = tmp_path / "grid.toml"
    grid.write_text(f'[batch]\nplan_timeout_s = 0.3\n[grid]\nplanners = ["{FAULTY}:SleepsForever"]\nduration = 2\n')
    assert main(["batch", str(grid), "-o", str(tmp_path / "out"), "--workers", "1", "--quiet"]) == 0
    from scenarios.batch import ResultStore

    with ResultStore(tmp_path / "out") as store:
        (row,) = store.rows()
    assert row["status"] == "done" and row["config"]["plan_timeout_s"] == 0.3, row["error"]
    assert row["summary"]["planner_faults"] == 1 and row["wall_s"] < 30.0
    r = json.loads((tmp_path / "out" / row["run_dir"] / "result.json").read_text())
    (event,) = _events(r, "planner_timeout")
    assert event["budget_s"] == 0.3 and r["config"]["plan_timeout_s"] == 0.3
