"""One task inside a worker process, whatever the engine: failures become records, never escape.

A task is a scene's nominal rollout or a job (a planner in a scene, given that rollout).
libsumo keeps one simulation per process, so a worker runs one task at a time. A soft
timeout (SIGALRM) interrupts a run between Python bytecodes with a readable error; the engines add
a hard timeout that kills the process for a run stuck inside C code.
"""
from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import threading
import time
import traceback
from pathlib import Path

from sumo_bridge.planner import RunAbort

from .inputs import INPUT, Placed, ShippedFileError, place
from .registry import JobOutcome, kind_of, scene_of
from .task import SCENE, RunRecord, RunTask

HARD_TIMEOUT_GRACE_S = 15.0  # the engines kill a worker this long after the soft timeout
# imported once per worker before its first task (the local pool's forkserver, Ray's worker set-up hook).
# Not torch: with torch imported in the forkserver, two forked workers ran stress jobs ~25 % slower.
PRELOAD = ["scenarios.batch.worker", "scenarios.closed_loop", "planners.idm"]


def preload() -> None:
    """Import what every task needs, so a worker's first task does not pay for it; give tqdm a thread lock,
    since its default multiprocessing lock is a semaphore that a killed worker would leak."""
    import importlib

    from tqdm import tqdm

    for name in PRELOAD:
        importlib.import_module(name)
    tqdm.set_lock(threading.RLock())


class RunTimeout(RunAbort):
    """The run took longer than its timeout.

    A RunAbort (a BaseException), so the bridge's planner guard, which turns every other exception of a
    planner into a recorded fault, lets it through when the alarm fires while a planner is being waited for.
    """


@contextlib.contextmanager
def soft_timeout(seconds: float):
    """Raise RunTimeout in the main thread after `seconds` (no-op off the main thread)."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "setitimer"):
        yield
        return

    def _raise(signum, frame):
        raise RunTimeout(f"run exceeded its {seconds:g} s timeout")

    old = signal.signal(signal.SIGALRM, _raise)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def _frames(exc: BaseException):
    """Traceback frames of the exception and of what it was raised from, innermost first."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        for fs in reversed(traceback.extract_tb(exc.__traceback__)):
            yield fs
        exc = exc.__cause__ or exc.__context__


def classify(exc: BaseException, planner: str) -> str:
    """sumo, planner, adversary, timeout, input or error: who failed, by the exception's type and where it came from."""
    from planners.registry import PlannerSpecError
    from sumo_bridge.session import SumoError

    if isinstance(exc, RunTimeout):
        return "timeout"
    if isinstance(exc, ShippedFileError):
        return INPUT
    if isinstance(exc, PlannerSpecError):
        return "planner"
    if isinstance(exc, SumoError) or type(exc).__module__.startswith(("libsumo", "traci")):
        return "sumo"
    if any(_adversary_frame(fs) for fs in _frames(exc)):
        return "adversary"
    owned = _planner_paths(planner)
    for fs in _frames(exc):
        name = os.path.realpath(fs.filename)
        if any(name == p or name.startswith(p + os.sep) for p in owned):
            return "planner"
        if "/libsumo/" in name or "/traci/" in name or name.endswith(os.path.join("sumo_bridge", "session.py")):
            return "sumo"
    return "error"


_STRESS_DIR = os.path.realpath(os.path.join(os.path.dirname(__file__), "..", "stress"))


def _adversary_frame(fs) -> bool:
    """A frame of the stress adversary: its controller, the replayed background, or building its model."""
    name = os.path.realpath(fs.filename)
    if not name.startswith(_STRESS_DIR + os.sep):
        return False
    return name.endswith(("adversary.py", "background.py")) or (name.endswith("runner.py") and fs.name == "make")


def _planner_paths(spec: str) -> list[str]:
    """Files whose frames belong to the planner: its module, or planners/ for the built-ins."""
    import sys

    if ":" in spec:
        module = sys.modules.get(spec.partition(":")[0])
        path = getattr(module, "__file__", None)
        return [os.path.realpath(path)] if path else []
    import planners

    return [os.path.realpath(os.path.dirname(planners.__file__))]


def execute(task: RunTask, run_dir: Path, scene_dir: Path | None = None,
            content: dict[str, bytes] | None = None) -> RunRecord:
    """Run `task`, its files ending up in `run_dir` (replaced); a job reads its scene's rollout from
    `scene_dir`. Its input files are put in this machine's cache first, each checked against its sha256
    (`content`: the bytes of those not there yet, by sha256)."""
    started = time.time()
    t0 = time.perf_counter()
    partial = run_dir.with_name(f"{run_dir.name}.partial-{os.getpid()}")
    shutil.rmtree(partial, ignore_errors=True)
    try:
        with soft_timeout(task.timeout_s):
            placed = place(task.inputs, content)
            outcome = _rollout(task, placed, partial) if task.stage == SCENE else \
                _job(task, placed, partial, scene_dir)
        shutil.rmtree(run_dir, ignore_errors=True)
        os.replace(outcome.run_dir, run_dir)  # the directory appears complete or not at all
        shutil.rmtree(partial, ignore_errors=True)
        status, kind_, error, detail = outcome.status, None, None, None
        summary, versions = outcome.summary, outcome.versions
    except BaseException as exc:  # noqa: BLE001 - every failure is data; the batch goes on
        if isinstance(exc, KeyboardInterrupt):
            raise
        _close_sumo()
        shutil.rmtree(partial, ignore_errors=True)
        status, kind_, summary, versions = "failed", classify(exc, task.planner), {}, {}
        message = " ".join(str(exc).split()) or type(exc).__name__
        error = f"{type(exc).__name__}: {message}"[:500]
        detail = "".join(traceback.format_exception(exc))[-8000:]
    return RunRecord(task.config_hash, status, kind_, error, summary,
                     str(run_dir) if status != "failed" else None, started, time.time(),
                     time.perf_counter() - t0, worker_name(), detail=detail, versions=versions)


def _params(task: RunTask, placed: Placed) -> dict:
    """The task's scene parameters with its route files where they lie on this machine."""
    return {**task.params, "routes": placed.routes} if task.params.get("routes") else dict(task.params)


def _rollout(task: RunTask, placed: Placed, out: Path) -> JobOutcome:
    from scenarios.rollout import sumo_rollout
    from scenarios.rundir import versions
    from scenarios.scene import prepare_scene

    scene = prepare_scene(scene_of(_params(task, placed), task.traffic, placed.network))
    rollout = sumo_rollout(scene)
    rollout.save(out)
    steps = rollout.log.num_steps if rollout.log is not None else 0
    return JobOutcome(out, {"steps": steps, "reason": rollout.reason, "warnings": scene.warnings}, versions())


def _job(task: RunTask, placed: Placed, out: Path, scene_dir: Path | None) -> JobOutcome:
    from planners.registry import PlannerRef
    from scenarios.rollout import Rollout

    if scene_dir is None or not Rollout.exists(scene_dir):
        raise RuntimeError(f"the scene rollout {task.scene_key} is missing at {scene_dir}")
    rollout = Rollout.load(scene_dir)
    stress = task.stress
    if placed.adversary is not None:
        stress = {**stress, "adversary": {**stress["adversary"], "weights": str(placed.adversary)}}
    planner = task.planner  # a checkpoint's label stays the driver's spec; it loads the placed file
    if placed.planner is not None:
        planner = PlannerRef(task.planner, task.planner.partition("@")[0], placed.planner)
    guidance = None if placed.guidance is None else str(placed.guidance)
    extra = {} if task.plan_timeout_s is None else {"plan_timeout": task.plan_timeout_s}
    if stress is not None and task.adversary_timeout_s is not None:
        extra["adversary_timeout"] = task.adversary_timeout_s
    return kind_of(stress).run(_params(task, placed), task.traffic, placed.network, planner, out, rollout,
                               guidance, **extra)


def _close_sumo() -> None:
    """Leave no simulation open after a failure (libsumo state is per process)."""
    with contextlib.suppress(Exception):
        import libsumo

        libsumo.close()
