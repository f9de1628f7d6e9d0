"""Ctrl-C (SIGINT) or SIGTERM of `batch` mid-run, then the same command again: exit 130 (SIGTERM: 143) with one
line, whether or not the process inherited SIGINT ignored; when the command returns none of its processes (workers,
the forkserver) is left; every job ends up stored exactly once, no run directory stands without its record.
(kill -9 of the driver, with stress jobs in the grid: tests/test_batch_resume.py; `stress` runs on the same engine.)"""
from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from scenarios.batch.store import done_count
from tests.processes import assert_all_gone, default_signals, descendants, marked, marked_env

pytestmark = pytest.mark.slow  # SUMO scenes, diffusion sampling or training: -m 'not slow' skips them

ROOT = Path(__file__).resolve().parents[1]
GRID = """
name = "interrupt"
[grid]
scenarios = ["nominal"]
traffic_models = ["idm", "krauss"]
seeds = 2
duration = 1
"""


def start(*args: str, logs: Path, mark: str = "", ignore_sigint: bool = False) -> subprocess.Popen:
    """The CLI in a session of its own, with the default SIGINT and SIGTERM dispositions whatever pytest
    inherited (a background job of a script starts with SIGINT ignored, and a child keeps that), unless
    ignore_sigint asks for that case. Its output goes to files, not pipes: a pipe stays open while any process
    that inherited it lives, so reading it to its end would wait for the forkserver too; the test waits for the
    command's own exit, as a shell or a scheduler does, and then looks for what is left."""
    logs.mkdir(parents=True, exist_ok=True)
    with open(logs / "stdout", "w") as out, open(logs / "stderr", "w") as err:
        return subprocess.Popen([sys.executable, "-m", "sumo_bridge_cli.main", *args], cwd=ROOT,
                                env=marked_env(mark), start_new_session=True,
                                preexec_fn=default_signals(ignore_sigint=ignore_sigint), stdout=out, stderr=err)


def finish(proc: subprocess.Popen, logs: Path, timeout: float) -> str:
    """Wait for the command itself; its stderr."""
    proc.wait(timeout=timeout)
    return (logs / "stderr").read_text()


def wait_for_a_finished_job(proc: subprocess.Popen, out: Path) -> set[int]:
    deadline = time.monotonic() + 120
    while done_count(out) < 1:
        assert proc.poll() is None, "ended before it could be interrupted"
        assert time.monotonic() < deadline, "no job finished within 120 s"
        time.sleep(0.05)
    kids = descendants(proc.pid)
    assert kids, "the batch should run its jobs in worker processes"
    return kids


def rows(out: Path) -> list[tuple]:
    conn = sqlite3.connect(out / "results.sqlite")
    try:
        return conn.execute("SELECT config_hash, status, run_dir FROM runs").fetchall()
    finally:
        conn.close()


def assert_every_dir_has_its_record(out: Path) -> None:
    dirs = sorted(p.name for p in (out / "runs").iterdir())
    recorded = sorted(Path(d).name for _, status, d in rows(out) if d)
    assert dirs == recorded, (dirs, recorded)


STOPS = {  # signal, SIGINT inherited ignored, exit code, the one stderr line
    "ctrl-c": (signal.SIGINT, False, 130, "sumo-bridge: interrupted"),
    "ctrl-c-with-sigint-inherited-ignored": (signal.SIGINT, True, 130, "sumo-bridge: interrupted"),
    "sigterm": (signal.SIGTERM, False, 143, "sumo-bridge: terminated"),
}


@pytest.mark.parametrize("stop", list(STOPS))
def test_ctrl_c_of_batch_stops_its_workers_and_a_resume_finishes_each_job_once(stop, tmp_path):
    signum, ignored, code, line = STOPS[stop]
    grid = tmp_path / "grid.toml"
    grid.write_text(GRID)
    out = tmp_path / "out"
    cmd = ("batch", str(grid), "-o", str(out), "--workers", "1", "--quiet")
    mark = f"{tmp_path.name}-{stop}"
    proc = start(*cmd, logs=tmp_path / "first", mark=mark, ignore_sigint=ignored)
    kids = wait_for_a_finished_job(proc, out)
    assert kids <= marked(mark)  # the forkserver and the worker carry the mark
    os.kill(proc.pid, signum)  # the driver only, as a terminal's Ctrl-C reaches it (workers ignore it)
    stderr = finish(proc, tmp_path / "first", 60)
    assert_all_gone(marked(mark), within_s=0.0)  # at once: the command is over only when all its processes are
    assert proc.returncode == code, stderr
    lines = [text for text in stderr.splitlines() if text.strip()]
    assert lines == [line], stderr
    first = rows(out)
    assert 1 <= len(first) < 4
    assert_every_dir_has_its_record(out)

    proc = start(*cmd, logs=tmp_path / "again", mark=mark)
    stderr = finish(proc, tmp_path / "again", 180)
    assert proc.returncode == 0, stderr
    assert_all_gone(marked(mark), within_s=0.0)
    final = rows(out)
    assert len(final) == 4 and len({h for h, _, _ in final}) == 4 and {s for _, s, _ in final} == {"done"}
    assert set(first) <= set(final)
    assert_every_dir_has_its_record(out)


def test_ctrl_c_while_the_run_waits_on_its_planner_stops_the_run(tmp_path):
    """A real SIGINT reaches the main thread as it waits on a planner stuck in plan(): the run stops (exit 130,
    the run directory without result.json), unlike a KeyboardInterrupt the planner raises itself
    (tests/test_planner_faults.py)."""
    flag = tmp_path / "planning"
    env = {**marked_env(tmp_path.name), "SUMO_BRIDGE_TEST_HANG_FLAG": str(flag)}
    logs = tmp_path / "logs"
    logs.mkdir()
    with open(logs / "stderr", "w") as err:
        proc = subprocess.Popen([sys.executable, "-m", "sumo_bridge_cli.main", "run", "--duration", "5", "--quiet",
                                 "--planner", "tests.faulty_planners:HangsAfterSaying", "--plan-timeout", "120",
                                 "-o", str(tmp_path / "runs")], cwd=ROOT, env=env, start_new_session=True,
                                preexec_fn=default_signals(), stdout=subprocess.DEVNULL, stderr=err)
    deadline = time.monotonic() + 60
    while not flag.exists():
        assert proc.poll() is None and time.monotonic() < deadline, (logs / "stderr").read_text()
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGINT)
    proc.wait(timeout=20)
    lines = [line for line in (logs / "stderr").read_text().splitlines() if line.strip()]
    assert proc.returncode == 130 and lines == ["sumo-bridge: interrupted"], lines
    (run,) = (tmp_path / "runs").iterdir()
    assert not (run / "result.json").exists()
    assert_all_gone(marked(tmp_path.name), within_s=0.0)
