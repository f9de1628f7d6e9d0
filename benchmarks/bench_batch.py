"""Batch throughput: 1 against 2 local workers, and Ray on this machine against the local pool.

Run: python benchmarks/bench_batch.py [--runs 12] [--duration 10]
Every measurement runs the same grid into a fresh batch directory with the networks already built
and the expert cache emptied, so each does the same work (closed loop + expert + metrics per run).
Ray's start-up is timed apart (a cluster is started once, not per batch); the local pool's worker
start-up is inside its time, since it pays that on every batch. Ray is timed twice: cold (its
workers import the bridge during the first runs) and warm (the same grid again on the instance). Prints figures from this one run.
"""
from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

from networks.cache import CACHE_ENV, cache_root
from scenarios.batch import BatchOptions, load_grid, plan, run_batch


def grid_text(runs: int, duration: float) -> str:
    models = ["idm", "krauss", "acc", "eidm"]
    seeds = max(1, runs // len(models))
    return f'name = "bench"\n[grid]\ntraffic_models = {models!r}\nseeds = {seeds}\nduration = {duration}\n'


def measure(grid, tmp: Path, tag: str, **opts) -> tuple[float, int]:
    shutil.rmtree(cache_root() / "experts", ignore_errors=True)
    out = tmp / tag
    tic = time.perf_counter()
    summary = run_batch(grid, BatchOptions(out=out, quiet=True, **opts))
    wall = time.perf_counter() - tic
    assert summary.failed == 0 and summary.done == summary.total, summary.line()
    return wall, summary.done


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=16)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--skip-ray", action="store_true")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-batch-"))
    os.environ.setdefault(CACHE_ENV, str(tmp / "cache"))
    path = tmp / "grid.toml"
    path.write_text(grid_text(args.runs, args.duration))
    grid = load_grid(path)
    plan(grid)  # build the networks once, outside every timing
    print(f"grid: {len(grid.runs)} runs of {args.duration:g} s (highway-3lane, 4 traffic models), {os.cpu_count()} CPUs")

    t1, n = measure(grid, tmp, "local-1", workers=1)
    print(f"local pool, 1 worker : {t1:6.1f} s  {n / t1:.2f} runs/s")
    t2, _ = measure(grid, tmp, "local-2", workers=2)
    print(f"local pool, 2 workers: {t2:6.1f} s  {n / t2:.2f} runs/s  speed-up {t1 / t2:.2f}x (target >= 1.7x)")
    if not args.skip_ray:
        import ray

        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        tic = time.perf_counter()
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
        ray.get(ray.remote(lambda: 0).options(num_cpus=1).remote())
        start = time.perf_counter() - tic
        try:
            tr, _ = measure(grid, tmp, "ray-2", engine="ray", workers=2)
            tw, _ = measure(grid, tmp, "ray-2-warm", engine="ray", workers=2)
        finally:
            ray.shutdown()
        print(f"ray, 2 CPUs, cold    : {tr:6.1f} s  {n / tr:.2f} runs/s  ray/local {tr / t2:.2f} "
              f"({100 * (tr / t2 - 1):+.0f} %, target within 10 %); ray.init took {start:.1f} s more")
        print(f"ray, 2 CPUs, warm    : {tw:6.1f} s  {n / tw:.2f} runs/s  ray/local {tw / t2:.2f} "
              f"({100 * (tw / t2 - 1):+.0f} %) - the same grid again on the same instance (workers imported)")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
