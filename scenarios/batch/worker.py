"""One run inside a worker process, whatever the engine: failures become records, never escape.

libsumo keeps one simulation per process, so a worker runs one configuration at a time. A soft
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

from .registry import scenario_kind
from .task import RunRecord, RunTask, summarise

HARD_TIMEOUT_GRACE_S = 15.0  # the engines kill a worker this long after the soft timeout


class RunTimeout(BaseException):
    """The run took longer than its timeout.

    A BaseException, so the bridge's `except Exception` around planner calls (which turns planner
    errors into recorded faults) does not swallow it when the alarm fires inside a planner.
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
    """sumo, planner, timeout or error: who failed, from where the exception came."""
    if isinstance(exc, RunTimeout):
        return "timeout"
    text = str(exc)
    if text.startswith(("cannot import planner", "cannot construct planner", "unknown planner")) or (
            text.startswith("planner ") and "needs reset" in text):
        return "planner"
    if text.startswith("SUMO") or type(exc).__module__.startswith(("libsumo", "traci")):
        return "sumo"
    owned = _planner_paths(planner)
    for fs in _frames(exc):
        name = os.path.realpath(fs.filename)
        if any(name == p or name.startswith(p + os.sep) for p in owned):
            return "planner"
        if "/libsumo/" in name or "/traci/" in name or name.endswith(os.path.join("sumo_bridge", "session.py")):
            return "sumo"
    return "error"


def _planner_paths(spec: str) -> list[str]:
    """Files whose frames belong to the planner: its module, or planners/ for the built-ins."""
    import sys

    if ":" in spec:
        module = sys.modules.get(spec.partition(":")[0])
        path = getattr(module, "__file__", None)
        return [os.path.realpath(path)] if path else []
    import planners

    return [os.path.realpath(os.path.dirname(planners.__file__))]


def execute(task: RunTask, net_path: Path, run_dir: Path) -> RunRecord:
    """Run `task` on the network at `net_path`, its files ending up in `run_dir` (replaced)."""
    started = time.time()
    t0 = time.perf_counter()
    partial = run_dir.with_name(f"{run_dir.name}.partial-{os.getpid()}")
    shutil.rmtree(partial, ignore_errors=True)
    try:
        kind = scenario_kind(task.scenario)
        with soft_timeout(task.timeout_s):
            inner, result = kind.run(dict(task.params), task.traffic, net_path, task.planner, partial)
        shutil.rmtree(run_dir, ignore_errors=True)
        os.replace(inner, run_dir)  # the run directory appears complete or not at all
        shutil.rmtree(partial, ignore_errors=True)
        status, kind_, error, detail, summary = "done", None, None, None, summarise(result)
        versions = result.get("versions", {})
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
                     str(run_dir) if status == "done" else None, started, time.time(),
                     time.perf_counter() - t0, worker_name(), detail=detail, versions=versions)


def _close_sumo() -> None:
    """Leave no simulation open after a failure (libsumo state is per process)."""
    with contextlib.suppress(Exception):
        import libsumo

        libsumo.close()
