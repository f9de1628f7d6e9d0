"""The same tiny grid on a local Ray instance: same runs, same identities, files back at the driver."""
from __future__ import annotations

import json

import pytest

from scenarios.batch import BatchOptions, ResultStore, load_grid, plan, run_batch

ray = pytest.importorskip("ray")

GRID = """
name = "tiny-ray"
[grid]
traffic_models = ["idm", "krauss"]
seeds = 2
duration = 4
"""


@pytest.fixture
def local_ray():
    import os

    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if ray.is_initialized():
        ray.shutdown()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        yield ray
    finally:
        ray.shutdown()


def test_tiny_grid_on_local_ray(tmp_path, local_ray):
    path = tmp_path / "grid.toml"
    path.write_text(GRID)
    grid = load_grid(path)
    out = tmp_path / "out"
    summary = run_batch(grid, BatchOptions(out=out, engine="ray", quiet=True))
    assert (summary.done, summary.failed) == (4, 0)
    assert ray.is_initialized()  # an instance the caller started is left to the caller
    with ResultStore(out) as store:
        rows = store.rows()
    assert {r["config_hash"] for r in rows} == {p.hash for p in plan(grid)}
    for r in rows:  # the run directory was shipped back and written next to the store
        run_dir = out / r["run_dir"]
        assert run_dir.parent == out / "runs"
        result = json.loads((run_dir / "result.json").read_text())
        assert r["summary"]["score"] == pytest.approx(result["metrics"]["score"])
        assert (run_dir / "fcd.xml").stat().st_size > 0 and (run_dir / "runlog.npz").is_file()
    again = run_batch(grid, BatchOptions(out=out, engine="ray", quiet=True))
    assert (again.skipped, again.done) == (4, 0)
