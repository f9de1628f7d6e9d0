"""The local engine: a pool of worker processes, one SUMO each, fed one task at a time.

Tasks may arrive while the pool runs (a finished scene rollout releases its jobs); workers start as
work appears, up to the pool's size.

Not concurrent.futures: a run stuck past its timeout must be killed without losing the pool, and
a worker that dies (a crash inside SUMO) must cost one run, not the batch. Workers are started
through forkserver (spawn where there is none), never plain fork, since libsumo holds global state;
the forkserver preloads the heavy imports so replacing a worker is cheap. A worker exits after a
failed run, so a broken libsumo state never leaks into the next run. Each worker also holds a
lifeline, a pipe whose other end only the driver has: when the driver dies (kill -9 included), the
pipe closes and the worker exits at once instead of finishing a run nobody will record.
"""
from __future__ import annotations

import multiprocessing as mp
import multiprocessing.connection as mpc
import os
import signal
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from networks.cache import CACHE_ENV, cache_root

from .task import RunRecord, RunTask
from .worker import HARD_TIMEOUT_GRACE_S, PRELOAD, worker_name

START_TIMEOUT_S = 120.0


def _context():
    methods = mp.get_all_start_methods()
    if "forkserver" in methods:
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(PRELOAD)
        return ctx
    return mp.get_context("spawn")


def _watch_lifeline(lifeline) -> None:
    """Block until the driver's end of the lifeline closes, then end the process (the driver is gone)."""
    try:
        lifeline.recv()
    except (EOFError, OSError):
        pass
    os._exit(0)


def _worker_main(conn, lifeline, cache: str) -> None:
    """Run tasks from the pipe until it closes; exit after a failure (fresh libsumo next time). `cache`: the
    driver's cache root, where it put the batch's input files: a forkserver keeps the environment it started
    with, so a worker would otherwise look in the cache of whatever driver started the forkserver first."""
    os.environ[CACHE_ENV] = cache
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the driver's to handle
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    threading.Thread(target=_watch_lifeline, args=(lifeline,), daemon=True, name="lifeline").start()
    from .worker import execute, preload

    preload()

    conn.send("ready")
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        rec = execute(task, Path(task.run_dir), Path(task.scene_dir) if task.scene_dir else None)
        try:
            conn.send(rec)
        except (BrokenPipeError, OSError):
            return
        if not rec.ok:
            return


@dataclass
class _Slot:
    proc: mp.process.BaseProcess
    conn: mpc.Connection
    lifeline: mpc.Connection  # the driver's end: closing it (or dying) ends the worker
    task: RunTask | None = None
    deadline: float = 0.0
    started: float = 0.0


class LocalPool:
    def __init__(self, workers: int):
        self.workers = max(1, workers)
        self.ctx = _context()
        self._started: list[_Slot] = []  # every worker of this run, stopped at its end whatever state it is in

    def _spawn(self) -> _Slot:
        parent, child = self.ctx.Pipe(duplex=True)
        watch, hold = self.ctx.Pipe(duplex=False)
        proc = self.ctx.Process(target=_worker_main, args=(child, watch, str(cache_root())), daemon=True, name="sumo-bridge-worker")
        proc.start()
        child.close()
        watch.close()
        slot = _Slot(proc, parent, hold)
        self._started.append(slot)
        return slot

    def _ready(self, slots: list[_Slot]) -> list[_Slot]:
        """Wait for each worker's hello: one that dies first means no worker can start (fail the batch)."""
        for slot in slots:
            ok = slot.conn.poll(START_TIMEOUT_S)
            try:
                hello = slot.conn.recv() if ok else None
            except (EOFError, OSError):
                hello = None
            if hello != "ready":
                for s in slots:
                    self._stop(s, kill=True)
                raise RuntimeError("batch worker processes cannot start (exit code "
                                   f"{slot.proc.exitcode}); a script that runs a batch needs an "
                                   "`if __name__ == '__main__':` guard (workers are started with forkserver/spawn)")
        return slots

    @staticmethod
    def _stop(slot: _Slot, kill: bool = False) -> None:
        if kill and slot.proc.is_alive():
            slot.proc.kill()
        else:
            try:
                slot.conn.send(None)
            except (BrokenPipeError, OSError):
                pass
        slot.proc.join(timeout=5.0)
        if slot.proc.is_alive():
            slot.proc.kill()
            slot.proc.join(timeout=5.0)
        slot.conn.close()
        slot.lifeline.close()

    def run(self, tasks: list[RunTask], on_record: Callable[[RunRecord], list[RunTask] | None]) -> None:
        """Run every task; `on_record` may hand back follow-up tasks (jobs a finished scene releases)."""
        queue = deque(tasks)
        idle: list[_Slot] = []
        busy: list[_Slot] = []
        try:
            while queue or busy:
                missing = min(self.workers, len(queue) + len(busy)) - len(idle) - len(busy)
                if missing > 0:  # start workers as work appears; replace those that exited
                    idle.extend(self._ready([self._spawn() for _ in range(missing)]))
                while queue and idle:
                    slot = idle.pop()
                    slot.task = queue.popleft()
                    slot.started = time.time()
                    slot.deadline = time.monotonic() + slot.task.timeout_s + HARD_TIMEOUT_GRACE_S
                    slot.conn.send(slot.task)
                    busy.append(slot)
                wait_s = max(0.0, min(s.deadline for s in busy) - time.monotonic())
                mpc.wait([s.conn for s in busy] + [s.proc.sentinel for s in busy], timeout=wait_s)
                for slot in list(busy):
                    rec = self._collect(slot)
                    if rec is None:
                        continue
                    busy.remove(slot)
                    slot.task = None
                    if rec.ok and slot.proc.is_alive():
                        idle.append(slot)
                    else:  # the worker exits after a failure by itself (or was killed at the hard timeout)
                        self._stop(slot)
                    queue.extend(on_record(rec) or ())
        finally:  # an interrupt may come between any two lines above: stop every worker started, once
            for slot in idle:
                self._stop(slot)
            for slot in self._started:
                if not slot.conn.closed:
                    self._stop(slot, kill=True)
            self._started.clear()

    def _collect(self, slot: _Slot) -> RunRecord | None:
        """The slot's record if its run is over: sent back, died, or past the hard timeout."""
        task = slot.task
        if slot.conn.poll():
            try:
                return slot.conn.recv()
            except (EOFError, OSError):
                pass
        elif slot.proc.is_alive():
            if time.monotonic() < slot.deadline:
                return None
            slot.proc.kill()
            return _failed(task, slot, "timeout",
                           f"RunTimeout: killed after {task.timeout_s + HARD_TIMEOUT_GRACE_S:g} s (hard timeout)")
        slot.proc.join(timeout=1.0)
        return _failed(task, slot, "worker", f"WorkerDied: worker process exited with code {slot.proc.exitcode} "
                                             "during the run (a crash in SUMO or the planner?)")


def _failed(task: RunTask, slot: _Slot, kind: str, error: str) -> RunRecord:
    now = time.time()
    pid = slot.proc.pid
    return RunRecord(task.config_hash, "failed", kind, error, started_at=slot.started, finished_at=now,
                     wall_s=now - slot.started, worker=f"{worker_name().split(':')[0]}:{pid}")
