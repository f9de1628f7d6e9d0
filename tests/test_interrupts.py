"""Ctrl-C (SIGINT) of `batch` mid-run, then the same command again: exit 130 with one line, no worker outlives
its driver, every job ends up stored exactly once, no run directory stands without its record. (kill -9 of the
driver, with stress jobs in the grid: tests/test_batch_resume.py; `stress` runs on the same engine.)"""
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
from tests.processes import assert_all_gone, descendants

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


def start(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "sumo_bridge_cli.main", *args], cwd=ROOT, env=os.environ.copy(),
                            start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for_a_finished_job(proc: subprocess.Popen, out: Path) -> set[int]:
    deadline = time.monotonic() + 120
    while done_count(out) < 1:
        assert proc.poll() is None, f"ended before it could be interrupted: {proc.communicate()}"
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


def test_ctrl_c_of_batch_stops_its_workers_and_a_resume_finishes_each_job_once(tmp_path):
    grid = tmp_path / "grid.toml"
    grid.write_text(GRID)
    out = tmp_path / "out"
    cmd = ("batch", str(grid), "-o", str(out), "--workers", "1", "--quiet")
    proc = start(*cmd)
    kids = wait_for_a_finished_job(proc, out)
    os.kill(proc.pid, signal.SIGINT)  # the driver only, as a terminal's Ctrl-C reaches it (workers ignore it)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert lines == ["sumo-bridge: interrupted"], stderr
    assert_all_gone(kids)
    first = rows(out)
    assert 1 <= len(first) < 4
    assert_every_dir_has_its_record(out)

    proc = start(*cmd)
    stdout, stderr = proc.communicate(timeout=180)
    assert proc.returncode == 0, stderr
    final = rows(out)
    assert len(final) == 4 and len({h for h, _, _ in final}) == 4 and {s for _, s, _ in final} == {"done"}
    assert set(first) <= set(final)
    assert_every_dir_has_its_record(out)
