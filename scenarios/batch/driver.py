"""Running a grid: resolve networks, hash every configuration, skip what the store has, run the rest.

Resume is the same call again: the pending set is the grid minus the committed rows, so a batch
killed at any point finishes the rest without redoing, duplicating or losing a run.
"""
from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from networks.errors import UserError

from .grid import Grid, RunSpec
from .identity import config_hash
from .netspec import PreparedNetwork, prepare
from .store import ResultStore, lock_batch_dir
from .task import RunRecord, RunTask

RUNS_DIR = "runs"


@dataclass
class BatchOptions:
    out: Path
    engine: str = "local"  # "local" or "ray"
    address: str | None = None  # Ray cluster address; None starts a local instance
    workers: int | None = None  # None: one per CPU
    quiet: bool = False
    retry_failed: bool = False
    timeout_s: float | None = None  # overrides the grid's per-run timeout


@dataclass
class BatchSummary:
    total: int
    skipped: int
    done: int
    failed: int
    wall_s: float
    store: Path

    def line(self) -> str:
        return (f"{self.total} runs in the grid: {self.skipped} already in the store, {self.done} done, "
                f"{self.failed} failed in {self.wall_s:.1f} s -> {self.store}")


@dataclass
class PlannedRun:
    spec: RunSpec
    net: PreparedNetwork
    config: dict
    hash: str


def plan(grid: Grid, quiet: bool = True) -> list[PlannedRun]:
    """Every run of the grid with its full configuration and hash (networks built as needed)."""
    specs = list(dict.fromkeys(r.network for r in grid.runs))
    nets = {}
    for spec in tqdm(specs, desc="networks", unit="net", disable=quiet or len(specs) < 2, leave=False):
        nets[spec] = prepare(spec)
    out = []
    for r in grid.runs:
        config = r.config(nets[r.network])
        out.append(PlannedRun(r, nets[r.network], config, config_hash(config)))
    return list({p.hash: p for p in out}.values())


def _executor(opts: BatchOptions, grid: Grid):
    workers = opts.workers or os.cpu_count() or 1
    if opts.engine == "local":
        from .local import LocalPool

        return LocalPool(workers)
    if opts.engine == "ray":
        from .ray_engine import RayEngine

        return RayEngine(opts.address, opts.workers, grid.ray.py_modules)
    raise UserError(f"unknown engine {opts.engine!r}; choose local or ray")


def _clean_partials(runs_dir: Path) -> None:
    """Leftovers of runs in flight when an earlier batch was killed."""
    if runs_dir.is_dir():
        for p in runs_dir.glob("*.partial-*"):
            shutil.rmtree(p, ignore_errors=True)


def run_batch(grid: Grid, opts: BatchOptions) -> BatchSummary:
    if opts.workers is not None and opts.workers < 1:
        raise UserError(f"--workers must be >= 1, got {opts.workers}")
    if opts.timeout_s is not None and opts.timeout_s <= 0:
        raise UserError(f"--timeout must be positive, got {opts.timeout_s}")
    out = Path(opts.out)
    try:
        lock = lock_batch_dir(out)
    except OSError as err:
        raise UserError(f"cannot write the batch directory {out}: {err.strerror or err}") from None
    wall = time.perf_counter()
    try:
        executor = _executor(opts, grid)
        planned = plan(grid, opts.quiet)
        with ResultStore(out) as store:
            finished = store.finished(opts.retry_failed)
            pending = [p for p in planned if p.hash not in finished]
            store.note_grid(grid.name, grid.text)
            runs_dir = out / RUNS_DIR
            _clean_partials(runs_dir)
            runs_dir.mkdir(parents=True, exist_ok=True)
            by_hash = {p.hash: p for p in pending}
            tasks = [_task(p, grid, opts, runs_dir) for p in pending]
            counts = {"done": 0, "failed": 0}
            bar = tqdm(total=len(tasks), desc=f"batch {grid.name}", unit="run", disable=opts.quiet,
                       dynamic_ncols=True)

            def on_record(rec: RunRecord) -> None:
                p = by_hash[rec.config_hash]
                store.record(grid.name, p.spec.factors(), p.config, rec)
                counts["done" if rec.ok else "failed"] += 1
                bar.set_postfix(done=counts["done"], failed=counts["failed"], refresh=False)
                bar.update(1)
                if not rec.ok and not opts.quiet:
                    bar.write(f"failed ({rec.error_kind}): {p.spec.factors()['network']} "
                              f"{p.spec.traffic.label} {p.spec.planner} seed {p.spec.params.get('seed')}: "
                              f"{(rec.error or '').splitlines()[0][:200]}")

            try:
                executor.run(tasks, on_record)
            finally:
                bar.close()
        return BatchSummary(len(planned), len(planned) - len(pending), counts["done"], counts["failed"],
                            time.perf_counter() - wall, out / "results.sqlite")
    finally:
        lock.close()


def _task(p: PlannedRun, grid: Grid, opts: BatchOptions, runs_dir: Path) -> RunTask:
    timeout = opts.timeout_s if opts.timeout_s is not None else grid.run_timeout(p.spec)
    return RunTask(config_hash=p.hash, scenario=p.spec.scenario, planner=p.spec.planner, params=dict(p.spec.params),
                   traffic=p.config["traffic"], net_digest=p.net.digest, net_name=p.net.path.name,
                   timeout_s=timeout, net_path=str(p.net.path), run_dir=str(runs_dir / p.hash[:16]))
