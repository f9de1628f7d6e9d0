"""Planners that misbehave at run time, loaded by the tests as tests.faulty_planners:Class."""
from __future__ import annotations

import sys
import time

import numpy as np

from planners.idm import IDMPlanner
from sumo_bridge.trajectory import Trajectory


class RaisesSometimes(IDMPlanner):
    """Raises on every 10th call, plans like IDM otherwise."""

    calls = 0

    def plan(self, obs):
        self.calls += 1
        if self.calls % 10 == 0:
            raise RuntimeError("planner exploded")
        return super().plan(obs)


class ReturnsNaN(IDMPlanner):
    def plan(self, obs):
        traj = super().plan(obs)
        if obs.time > 2.0:
            traj.x[5] = np.nan
        return traj


class WrongShape:
    def reset(self, context):
        pass

    def plan(self, obs):
        return Trajectory(t=np.arange(3) * 0.1, x=np.zeros(4), y=np.zeros(3), heading=np.zeros(3))


class Crawl(IDMPlanner):
    """Slows to 5 m/s: the traffic behind must react."""

    def reset(self, context):
        super().reset(context)
        self.p = type(self.p)(target_speed=5.0, decel=3.0, accel=2.0)


class KillsItsProcess(IDMPlanner):
    """Ends the whole worker process, as a crash inside native code would."""

    def plan(self, obs):
        import os

        os._exit(3)


class SleepsForever(IDMPlanner):
    """Plans like IDM three times, then never returns from plan(): only the plan budget ends the wait."""

    def plan(self, obs):
        self.calls = getattr(self, "calls", 0) + 1
        if self.calls > 3:
            while True:
                time.sleep(60.0)
        return super().plan(obs)


class RaisesOnReset(IDMPlanner):
    """reset() fails: the run must go on, on the fallback, without ever calling plan()."""

    plans = 0  # counted on the class: the test reads it after an in-process run

    def reset(self, context):
        raise RuntimeError("no weights here")

    def plan(self, obs):
        type(self).plans += 1
        return super().plan(obs)


class ExitsInPlan(IDMPlanner):
    """Calls sys.exit() from the third plan on, as a careless script would."""

    def plan(self, obs):
        self.calls = getattr(self, "calls", 0) + 1
        if self.calls >= 3:
            sys.exit(3)
        return super().plan(obs)


class Slow(IDMPlanner):
    """IDM taking 0.1 s of wall-clock time per plan: well within a plan budget, slow for a run timeout."""

    def plan(self, obs):
        time.sleep(0.1)
        return super().plan(obs)


class RunsRedLights(IDMPlanner):
    """IDM that never looks at the traffic lights."""

    def _stop_line(self, obs, path, s0, lanes, v):
        return np.inf


class InterruptsInPlan(IDMPlanner):
    """Raises KeyboardInterrupt from its third plan on, as code that stops itself that way would: a planner
    fault, not the user's Ctrl-C."""

    def plan(self, obs):
        self.calls = getattr(self, "calls", 0) + 1
        if self.calls >= 3:
            raise KeyboardInterrupt("the planner's own")
        return super().plan(obs)


class InterruptsOnReset(IDMPlanner):
    def reset(self, context):
        raise KeyboardInterrupt


class HangsAfterSaying(IDMPlanner):
    """Plans like IDM twice, then creates the file $SUMO_BRIDGE_TEST_HANG_FLAG and never returns: the moment a
    test interrupts the run while the main thread waits on the planner."""

    def plan(self, obs):
        self.calls = getattr(self, "calls", 0) + 1
        if self.calls > 2:
            import os
            from pathlib import Path

            Path(os.environ["SUMO_BRIDGE_TEST_HANG_FLAG"]).touch()
            while True:
                time.sleep(60.0)
        return super().plan(obs)
