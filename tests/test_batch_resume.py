"""kill -9 of the driver in the middle of a batch of nominal and stress jobs, start it again: no worker
outlives the driver, every job ends up in the store exactly once, and every scene's rollout is computed once."""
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
name = "resume"
[grid]
scenarios = ["nominal", "lead-brake-straight"]
traffic_models = ["idm", "krauss"]
seeds = 1
duration = 1
"""


def batch(grid: Path, out: Path, **kw) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "sumo_bridge_cli.main", "batch", str(grid), "-o", str(out), "--workers", "1",
           "--quiet"]
    return subprocess.Popen(cmd, cwd=ROOT, env=os.environ.copy(), start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def rows(out: Path) -> list[tuple]:
    conn = sqlite3.connect(out / "results.sqlite")
    try:
        return conn.execute("SELECT config_hash, status, finished_at FROM runs").fetchall()
    finally:
        conn.close()


def test_kill_9_then_resume_finishes_every_run_exactly_once(tmp_path):
    grid = tmp_path / "grid.toml"
    grid.write_text(GRID)
    out = tmp_path / "out"
    proc = batch(grid, out)
    deadline = time.monotonic() + 90
    try:
        while done_count(out) < 1:
            assert proc.poll() is None, f"batch ended before it could be killed: {proc.communicate()}"
            assert time.monotonic() < deadline, "no run finished within 90 s"
            time.sleep(0.05)
        workers = descendants(proc.pid)
    finally:
        os.kill(proc.pid, signal.SIGKILL)  # the driver alone, mid-batch: its workers must notice and exit
        proc.wait(timeout=30)
    assert_all_gone(workers)
    first = rows(out)
    assert 1 <= len(first) < 4, "the kill should land in the middle of the batch"

    proc = batch(grid, out)
    stdout, stderr = proc.communicate(timeout=180)
    assert proc.returncode == 0, stderr
    assert f"{len(first)} already in the store" in stdout
    final = rows(out)
    hashes = [h for h, _, _ in final]
    assert len(final) == 4 and len(set(hashes)) == 4
    assert {s for _, s, _ in final} == {"done"}
    assert set(first) <= set(final)  # finished runs were not redone (same row, same finish time)
    run_dirs = sorted(p.name for p in (out / "runs").iterdir())
    assert run_dirs == sorted(h[:16] for h in hashes)  # one directory per run, no leftovers
    conn = sqlite3.connect(out / "results.sqlite")
    try:
        scenes = conn.execute("SELECT rollouts FROM scenes").fetchall()
    finally:
        conn.close()
    # four scene keys (a stress scene's defaults differ from nominal's); a rollout lost to the kill is redone
    assert len(scenes) == 4 and all(n == 1 for (n,) in scenes)
