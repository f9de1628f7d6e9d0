"""Planner calls contained: one persistent thread per planner, a time budget per call, faults as events.

Every call into a planner (the ego's reset() and plan(), the stress adversary's reset() and sample())
goes through a PlannerGuard: it runs in the planner's own daemon thread while the main thread waits
at most the budget. Whatever the call raises - SystemExit, KeyboardInterrupt and other BaseExceptions
included - becomes a PlannerFault the caller turns into the braking fallback and an event: Python runs
signal handlers in the main thread only, so a KeyboardInterrupt that comes out of the planner's thread is
the planner's own doing, never the user's Ctrl-C. What stops the run is what reaches the waiting main
thread - a real Ctrl-C or SIGTERM (KeyboardInterrupt), the batch engine's soft timeout (RunAbort) - and a
RunAbort raised on purpose (sumo_bridge.planner's contract). A call past its budget is a timeout: the
planner is abandoned (its thread may stay busy; it is a daemon) and every later call gets the
fallback without a new event. A guard whose reset() failed is abandoned the same way, and so is one
whose planner raised PlannerLost (a remote planner whose connection is gone): one fault event, then the
fallback.

The main thread waits on a timed queue get, which signal handlers interrupt: Ctrl-C and the batch
worker's SIGALRM soft timeout still end a run whose planner is stuck. reset() and plan() share one
thread, so a planner's thread-local state (torch grad mode, thread counts) carries from one to the other.
"""
from __future__ import annotations

import math
import queue
import threading
import time
import weakref
from typing import Any, Callable

from .planner import DEFAULT_PLAN_TIMEOUT_S, Planner, PlannerContext, PlannerLost, RunAbort
from .trajectory import Trajectory

FAULT, TIMEOUT, ABANDONED = "fault", "timeout", ""


def plan_budget(timeout_s: float | None, plan_timeout_s: float | None = None, models: int = 1,
                what: str = "--plan-timeout", timeout_what: str = "--timeout") -> float:
    """Seconds per call into a planner; the one rule of `run`, `stress` and grids. With a run timeout, at most
    timeout_s / (models + 1): each guarded model of the run (the ego's planner, 1; a stress job's ego in its two
    runs and the adversary, 3) may then time out once and the run still end within its timeout instead of
    waiting on a planner past it. Unset, the budget is DEFAULT_PLAN_TIMEOUT_S within that bound; set above it,
    a UserError naming both values (a budget the run cannot honour is refused, not silently cut)."""
    from networks.errors import UserError  # noqa: PLC0415

    cap = None if timeout_s is None else timeout_s / (models + 1)
    if plan_timeout_s is None:
        return DEFAULT_PLAN_TIMEOUT_S if cap is None else min(DEFAULT_PLAN_TIMEOUT_S, cap)
    if cap is not None and plan_timeout_s > cap:
        share = {1: "half", 3: "a quarter"}.get(models, f"1/{models + 1}")
        raise UserError(f"{what} {plan_timeout_s:g} s is more than {share} of {timeout_what} {timeout_s:g} s "
                        f"({cap:g} s): each guarded planner of the run ({models}) must be able to time out once "
                        "within its timeout; lower the plan budget or raise the timeout")
    return float(plan_timeout_s)


class PlannerFault(Exception):
    """A guarded call gave no answer. kind: FAULT (it raised), TIMEOUT (past its budget) or ABANDONED
    (not called: the planner failed for good earlier, already recorded)."""

    def __init__(self, kind: str, error: str, budget_s: float):
        super().__init__(error)
        self.kind, self.error, self.budget_s = kind, error, budget_s


def _serve(calls: queue.SimpleQueue, answers: queue.SimpleQueue) -> None:
    """The planner's thread: run calls until the None sentinel; answer (seq, value, error) for each."""
    while True:
        item = calls.get()
        if item is None:
            return
        seq, fn, args = item
        del item
        try:
            answers.put((seq, fn(*args), None))
        except BaseException as err:  # noqa: BLE001 - handed to the caller, who decides
            answers.put((seq, None, err))
        del fn, args


class PlannerGuard:
    """Calls into one planner, in its own thread, within `budget_s` seconds each."""

    def __init__(self, budget_s: float = DEFAULT_PLAN_TIMEOUT_S, name: str = "planner"):
        if not (isinstance(budget_s, (int, float)) and math.isfinite(budget_s) and budget_s > 0):
            raise ValueError(f"a planner's time budget must be a finite number of seconds > 0, got {budget_s!r}")
        self.budget_s, self.name = float(budget_s), name
        self.abandoned: str | None = None  # why the planner is called no more
        self._calls: queue.SimpleQueue | None = None
        self._answers: queue.SimpleQueue | None = None
        self._thread: threading.Thread | None = None
        self._seq = 0

    def call(self, fn: Callable, *args) -> Any:
        """fn(*args) in the planner's thread: its value, else PlannerFault (a KeyboardInterrupt the planner
        raises is one too; KeyboardInterrupt delivered to the waiting main thread and RunAbort propagate)."""
        if self.abandoned is not None:
            raise PlannerFault(ABANDONED, self.abandoned, self.budget_s)
        if self._thread is None:
            self._start()
        self._seq += 1
        self._calls.put((self._seq, fn, args))
        deadline = time.monotonic() + self.budget_s
        try:
            while True:
                try:  # a timed wait: signal handlers (SIGALRM, SIGINT) run while it waits, and may raise
                    seq, value, err = self._answers.get(timeout=max(0.0, deadline - time.monotonic()))
                except queue.Empty:
                    if time.monotonic() < deadline:
                        continue
                    self.abandoned = f"abandoned after a call took more than {self.budget_s:g} s"
                    raise PlannerFault(TIMEOUT, f"no answer within {self.budget_s:g} s", self.budget_s) from None
                if seq == self._seq:
                    break
        except BaseException:
            self.abandon("interrupted while it planned")  # its answer may still come: never read as another's
            raise
        if err is None:
            return value
        if isinstance(err, RunAbort):
            raise err
        if isinstance(err, PlannerLost):  # it can answer no more: one fault, then the fallback
            self.abandon(f"lost: {err}")
        raise PlannerFault(FAULT, f"{type(err).__name__}: {err}", self.budget_s) from err

    def abandon(self, why: str) -> None:
        """Call the planner no more (every later call: ABANDONED)."""
        if self.abandoned is None:
            self.abandoned = why

    def close(self) -> None:
        """Let the planner's thread end once it is idle (a busy one is a daemon: it never blocks an exit)."""
        if self._calls is not None:
            self._calls.put(None)
            self._calls = None
            self.abandon("closed")

    def _start(self) -> None:
        self._calls, self._answers = queue.SimpleQueue(), queue.SimpleQueue()
        self._thread = threading.Thread(target=_serve, args=(self._calls, self._answers), name=f"{self.name}-calls",
                                        daemon=True)
        self._thread.start()
        weakref.finalize(self, self._calls.put, None)  # a guard dropped without close() frees its thread too

    def event(self, err: BaseException, t: float, prefix: str = "planner", phase: str = "plan") -> dict | None:
        """The event a failed call leaves (None: nothing new, the planner was abandoned before).
        `err` is a PlannerFault, or any exception the caller met checking the answer."""
        base = {"t": round(float(t), 3)}
        if isinstance(err, PlannerFault):
            if err.kind == ABANDONED:
                return None
            if err.kind == TIMEOUT:
                return {**base, "kind": f"{prefix}_timeout", "phase": phase, "budget_s": err.budget_s,
                        "error": err.error}
            error = err.error
        else:
            error = f"{type(err).__name__}: {err}"
        return {**base, "kind": f"{prefix}_fault", "phase": phase, "error": error}


class GuardedPlanner:
    """The ego's planner behind a PlannerGuard: reset() never raises (a failure is an event at t = 0 and
    the fallback for the whole run); plan() returns the planner's answer or raises PlannerFault."""

    def __init__(self, planner: Planner, budget_s: float = DEFAULT_PLAN_TIMEOUT_S, name: str = "planner"):
        self.planner = planner
        self.guard = PlannerGuard(budget_s, name)
        self.reset_events: list[dict] = []

    @property
    def observation_config(self):
        return getattr(self.planner, "observation_config", None)

    @property
    def neighbor_predictions(self):
        return getattr(self.planner, "neighbor_predictions", None)

    def reset(self, context: PlannerContext) -> None:
        try:
            self.guard.call(self.planner.reset, context)
        except PlannerFault as err:
            event = self.guard.event(err, 0.0, phase="reset")
            if event is not None:
                self.reset_events.append(event)
            self.guard.abandon(f"reset() failed: {err.error}")

    def plan(self, observation) -> Trajectory:
        return self.guard.call(self.planner.plan, observation)

    def close(self) -> None:
        self.guard.close()
        closer = getattr(self.planner, "close", None)  # the planner's own resources (sumo_bridge.planner)
        if callable(closer):
            try:
                closer()
            except Exception:  # noqa: BLE001 - the run is over; nothing to fall back on
                pass
