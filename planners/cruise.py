"""The floor baseline: straight ahead at constant speed, blind to the road and to the traffic.

`cruise` keeps the heading and the speed the ego has at its first plan, for the whole run: a straight line
in the world, whatever the road does. Every table that shows it shows the score a planner earns for doing
nothing; a planner that scores near it on a kind of scene is not being asked anything there.
"""
from __future__ import annotations

import numpy as np

from sumo_bridge.observation import Observation
from sumo_bridge.planner import PLAN_HORIZON_S, PlannerContext
from sumo_bridge.trajectory import Trajectory


class CruisePlanner:
    def reset(self, context: PlannerContext) -> None:
        self.dt = context.dt
        self.line: tuple[float, float, float] | None = None  # world x, y, heading of the first plan's pose
        self.speed = 0.0

    def plan(self, obs: Observation) -> Trajectory:
        ox, oy, oh = (float(v) for v in obs.origin)
        if self.line is None:
            self.line, self.speed = (ox, oy, oh), max(float(obs.ego_state[0]), 0.0)
        x0, y0, h0 = self.line
        c, s = np.cos(h0), np.sin(h0)
        along = (ox - x0) * c + (oy - y0) * s  # where the ego is along its line now
        t = np.arange(int(round(PLAN_HORIZON_S / self.dt)) + 1) * self.dt
        d = along + self.speed * t
        world = Trajectory(t, x0 + d * c, y0 + d * s, np.full_like(t, h0), "world", np.full_like(t, self.speed))
        return world.to_ego(ox, oy, oh)
