"""Running a grid: resolve networks, hash every configuration, skip what the store has, run the rest.

Two stages share the engine: each pending job's scene gets its nominal rollout first (once per scene
key, kept in OUT/scenes/ and counted in the store), and a job is handed to the engine as soon as its
scene's rollout is in. Resume is the same call again: the pending set is the grid minus the committed
rows, so a batch killed at any point finishes the rest without redoing, duplicating or losing a job.
"""
from __future__ import annotations

import os
import re
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from networks.bounds import TIMEOUT_S, WORKERS
from networks.errors import UserError

from scenarios.rollout import Rollout

from .grid import Grid, RunSpec
from .identity import config_hash
from .inputs import INPUT, JobInputs, Shipper
from .netspec import PreparedNetwork, prepare
from .registry import scene_params
from .store import ResultStore, lock_batch_dir
from .task import SCENE, RunRecord, RunTask

RUNS_DIR, SCENES_DIR = "runs", "scenes"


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
    skipped: int  # already in the store
    done: int
    failed: int
    wall_s: float
    store: Path
    rollouts: int = 0  # scene rollouts computed by this call
    no_candidate: int = 0  # stress jobs stored as skipped (no adversary candidate)

    def line(self) -> str:
        extra = f" ({self.no_candidate} without an adversary candidate)" if self.no_candidate else ""
        return (f"{self.total} jobs in the grid: {self.skipped} already in the store, {self.done} done{extra}, "
                f"{self.failed} failed, {self.rollouts} scene rollouts in {self.wall_s:.1f} s -> {self.store}")


@dataclass
class PlannedRun:
    spec: RunSpec
    net: PreparedNetwork
    config: dict
    hash: str
    scene_config: dict
    scene_key: str
    inputs: JobInputs | None = None  # its files by content (ship_inputs)
    scene_inputs: JobInputs | None = None  # ... those of its scene's rollout


def plan(grid: Grid, quiet: bool = True) -> list[PlannedRun]:
    """Every run of the grid with its full configuration and hash (networks built as needed)."""
    specs = list(dict.fromkeys(r.network for r in grid.runs))
    nets = {}
    for spec in tqdm(specs, desc="networks", unit="net", disable=quiet or len(specs) < 2, leave=False):
        nets[spec] = prepare(spec)
    out = []
    for r in grid.runs:
        net = nets[r.network]
        config, scene = r.config(net), r.scene_config(net)
        out.append(PlannedRun(r, net, config, config_hash(config), scene, config_hash(scene)))
    return list({p.hash: p for p in out}.values())


def _check_clocks(planned: list[PlannedRun]) -> None:
    """Each scene on a SUMO scenario's clock or with its ego from the demand (an unknown vehicle id, a window
    with nobody departing, a trip no road connects), prepared once here: one line before any worker."""
    from scenarios.scene import prepare_scene

    from .registry import scene_of

    seen: set[tuple] = set()
    for p in planned:
        params = p.spec.params
        if all(params.get(k) is None for k in ("ego", "begin", "ego_route")) and params.get("warmup", 0.0) is not None:
            continue
        key = (str(p.net.path), repr(sorted(params.items())), repr(p.spec.traffic))
        if key not in seen:
            seen.add(key)
            try:
                prepare_scene(scene_of(params, p.spec.traffic_config(), p.net.path))
            except UserError as err:
                raise UserError(f"{p.spec.scenario}: {err}") from None


def check_inputs(planned: list[PlannedRun], grid: Grid, opts: BatchOptions) -> None:
    """What every job of a kind shares, checked once here before any worker starts, so that a bad one is one
    line and exit 2 instead of every job failing alike: each plan budget against its job timeout, each network
    (a road the ego may drive), each route file against the network it runs on, each checkpoint the ego or
    the adversary loads (the shipped ones included)."""
    from networks.lanemap import LaneMap
    from networks.routes import check_route_files

    nets: dict[Path, LaneMap] = {}
    pairs: set[tuple[str, Path]] = set()
    weights: dict[tuple[Path, str], str] = {}
    for p in planned:
        timeout = opts.timeout_s if opts.timeout_s is not None else grid.run_timeout(p.spec)
        p.spec.plan_budget(timeout)
        if p.net.path not in nets:
            nets[p.net.path] = LaneMap.from_net(p.net.path)
        if p.spec.params.get("routes"):
            pairs.add((p.spec.params["routes"], p.net.path))
        for _, path, decoder, who in p.spec.weight_files():
            if decoder is not None:  # a sumo-bridge diffusion checkpoint (a module:Class checks its own)
                weights.setdefault((path, decoder), who)
    for routes, net in sorted(pairs):
        check_route_files(routes, nets[net], "routes")
    _check_clocks(planned)
    if weights:
        from planners.diffusion import checkpoint

        for (path, decoder), who in weights.items():
            try:
                checkpoint.check(path, decoder)
            except UserError as err:
                raise UserError(f"{who}: {err}") from None


def ship_inputs(planned: list[PlannedRun]) -> None:
    """Every file the jobs read, copied into the driver's cache by content and named in each job by its
    sha256 (inputs.py): from here on no task reads a path the user gave, on this machine or another."""
    from planners.registry import split_weights

    shipper = Shipper()
    for p in planned:
        network, routes = shipper.network(p.net.path), shipper.routes(p.spec.params.get("routes"))
        weights = split_weights(p.spec.planner)[1]
        stress = p.spec.stress.adversary.weights if p.spec.stress is not None else ""
        p.scene_inputs = JobInputs(network, routes)
        p.inputs = JobInputs(network, routes, shipper.ship(weights) if weights else None,
                             shipper.ship(stress) if stress else None,
                             shipper.ship(p.spec.guidance) if p.spec.guidance else None)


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


RUN_DIR_NAME = re.compile(r"[0-9a-f]{16}")


def _clean_orphans(runs_dir: Path, store: ResultStore) -> None:
    """Run directories the store has no record of (a worker finished as its driver was killed): the
    job is pending and will be run again, so a directory never stands without its record."""
    if not runs_dir.is_dir():
        return
    kept = {Path(r["run_dir"]).name for r in store.rows() if r.get("run_dir")}
    for p in runs_dir.iterdir():
        if p.is_dir() and RUN_DIR_NAME.fullmatch(p.name) and p.name not in kept:
            shutil.rmtree(p, ignore_errors=True)


def run_batch(grid: Grid, opts: BatchOptions) -> BatchSummary:
    if opts.workers is not None:
        WORKERS.check("--workers", opts.workers)  # the CLI's bounds, for callers from Python
    if opts.timeout_s is not None:
        TIMEOUT_S.check("--timeout", opts.timeout_s)
    out = Path(opts.out)
    wall = time.perf_counter()
    planned = plan(grid, opts.quiet)  # networks built or taken from the cache: nothing under OUT is touched yet
    check_inputs(planned, grid, opts)  # a bad shared input is one line before the store, any worker or Ray
    ship_inputs(planned)  # no task reads the user's paths after this line
    try:
        lock = lock_batch_dir(out)
    except OSError as err:
        raise UserError(f"cannot write the batch directory {out}: {err.strerror or err}") from None
    try:
        with ResultStore(out) as store:  # a store that is not ours fails before any worker starts
            executor = _executor(opts, grid)
            finished = store.finished(opts.retry_failed)
            pending = [p for p in planned if p.hash not in finished]
            store.note_grid(grid.name, grid.text)
            runs_dir, scenes_dir = out / RUNS_DIR, out / SCENES_DIR
            for d in (runs_dir, scenes_dir):
                _clean_partials(d)
                d.mkdir(parents=True, exist_ok=True)
            _clean_orphans(runs_dir, store)
            stages = _Stages(grid, opts, store, pending, runs_dir, scenes_dir)
            bar = tqdm(total=len(pending), desc=f"batch {grid.name}", unit="job", disable=opts.quiet,
                       dynamic_ncols=True)
            stages.bar = bar
            try:
                stages.fail_known_scenes()
                executor.run(stages.initial(), stages.on_record)
            finally:
                bar.close()
                for d in (runs_dir, scenes_dir):  # an interrupt leaves no half-written run behind
                    _clean_partials(d)
        c = stages.counts
        return BatchSummary(len(planned), len(planned) - len(pending), c["done"] + c["skipped"], c["failed"],
                            time.perf_counter() - wall, out / "results.sqlite", c["rollouts"], c["skipped"])
    finally:
        lock.close()


class _Stages:
    """Scene rollouts first, each job released to the engine when its scene's rollout is in."""

    def __init__(self, grid: Grid, opts: BatchOptions, store: ResultStore, pending: list[PlannedRun],
                 runs_dir: Path, scenes_dir: Path):
        self.grid, self.opts, self.store, self.runs_dir, self.scenes_dir = grid, opts, store, runs_dir, scenes_dir
        self.jobs = {p.hash: p for p in pending}
        self.counts = {"done": 0, "skipped": 0, "failed": 0, "rollouts": 0}
        self.bar = None
        known = store.scenes(opts.retry_failed)
        self.failed = {k: s for k, s in known.items() if s["status"] == "failed"}
        self.scenes: dict[str, PlannedRun] = {}  # scene key -> the first job that needs it
        self.waiting: dict[str, list[RunTask]] = {}
        for p in pending:
            self.scenes.setdefault(p.scene_key, p)
        # a rollout that no longer loads (truncated, bit-flipped) is removed and computed again
        self.ready = {k for k, s in known.items() if s["status"] == "done" and s["path"] and k in self.scenes
                      and Rollout.usable(s["path"])}

    def scene_dir(self, key: str) -> Path:
        return self.scenes_dir / key[:16]

    def initial(self) -> list[RunTask]:
        tasks = []
        for key, p in self.scenes.items():
            if key not in self.ready and key not in self.failed:
                tasks.append(self._scene_task(p))
        for p in self.jobs.values():
            if p.scene_key in self.ready:
                tasks.append(self._task(p))
            elif p.scene_key not in self.failed:
                self.waiting.setdefault(p.scene_key, []).append(self._task(p))
        return tasks

    def fail_known_scenes(self) -> None:
        """Jobs of a scene whose rollout failed before (and failures are not retried) fail with it."""
        for p in [p for p in self.jobs.values() if p.scene_key in self.failed]:
            s = self.failed[p.scene_key]
            self._job_record(p, RunRecord(p.hash, "failed", s["error_kind"], f"scene rollout failed: {s['error']}",
                                          finished_at=time.time(), worker=s["worker"] or ""))

    def on_record(self, rec: RunRecord) -> list[RunTask]:
        """Store a finished task; a scene's rollout releases the jobs that wait for it. A shipped file that
        does not match its digest stops the batch (one line, the task stays pending)."""
        if rec.error_kind == INPUT:
            raise UserError((rec.error or "").partition(": ")[2] or "a shipped input file does not match")
        if rec.config_hash in self.jobs:
            self._job_record(self.jobs[rec.config_hash], rec)
            return []
        p = self.scenes[rec.config_hash]
        self.store.record_scene(p.scene_config, rec)
        self.counts["rollouts"] += 1
        for warning in rec.summary.get("warnings", []):  # once per scene, not once per job
            tqdm.write(f"warning: {p.spec.scenario} on {p.spec.network.label}: {warning}", file=sys.stderr)
        waiting = self.waiting.pop(rec.config_hash, [])
        if rec.ok:
            return waiting
        for task in waiting:
            self._job_record(self.jobs[task.config_hash], RunRecord(
                task.config_hash, "failed", rec.error_kind, f"scene rollout failed: {rec.error}", detail=rec.detail,
                started_at=rec.started_at, finished_at=rec.finished_at, worker=rec.worker))
        return []

    def _job_record(self, p: PlannedRun, rec: RunRecord) -> None:
        self.store.record(self.grid.name, p.spec.factors(), p.config, rec)
        status = rec.status if rec.status in self.counts else "failed"
        self.counts[status] += 1
        bar = self.bar
        bar.set_postfix(done=self.counts["done"], skipped=self.counts["skipped"], failed=self.counts["failed"],
                        rollouts=self.counts["rollouts"], refresh=False)
        bar.update(1)
        if not rec.ok and not self.opts.quiet:
            bar.write(f"failed ({rec.error_kind}): {p.spec.scenario} {p.spec.factors()['network']} "
                      f"{p.spec.traffic.label} {p.spec.planner} seed {p.spec.params.get('seed')}: "
                      f"{(rec.error or '').splitlines()[0][:200]}")

    def _timeout(self, p: PlannedRun) -> float:
        return self.opts.timeout_s if self.opts.timeout_s is not None else self.grid.run_timeout(p.spec)

    def _scene_task(self, p: PlannedRun) -> RunTask:
        return RunTask(config_hash=p.scene_key, scenario=p.spec.scenario, planner="", stage=SCENE,
                       params=scene_params(p.spec.params), traffic=p.config["traffic"], inputs=p.scene_inputs,
                       timeout_s=self._timeout(p), run_dir=str(self.scene_dir(p.scene_key)))

    def _task(self, p: PlannedRun) -> RunTask:
        return RunTask(config_hash=p.hash, scenario=p.spec.scenario, planner=p.spec.planner, params=dict(p.spec.params),
                       traffic=p.config["traffic"], inputs=p.inputs, timeout_s=self._timeout(p),
                       run_dir=str(self.runs_dir / p.hash[:16]),
                       scene_key=p.scene_key, scene_dir=str(self.scene_dir(p.scene_key)),
                       stress=p.spec.stress.to_dict() if p.spec.stress is not None else None,
                       plan_timeout_s=p.spec.plan_budget(self._timeout(p)),
                       adversary_timeout_s=p.spec.plan_budget(self._timeout(p), default=True))
