"""An example planner to copy: keep the route lane at constant speed, using the observation only.

Run it with `sumo-bridge run --planner planners.example:KeepLanePlanner`. A planner is any class
with `reset(context)` and `plan(observation) -> Trajectory` (sumo_bridge.planner.Planner); it loads
from `package.module:Class`, so your own lives in your own package.

Everything here is in the ego frame (origin at the rear axle, x forward): the observation's route
lanes are sampled centreline points, and the returned trajectory is 8 s of rear-axle poses.
"""
from __future__ import annotations

import numpy as np

from sumo_bridge.observation import Observation
from sumo_bridge.planner import PLAN_HORIZON_S, PlannerContext
from sumo_bridge.trajectory import Trajectory


class KeepLanePlanner:
    def __init__(self, speed: float | None = None):
        self.speed = speed  # None: keep the current speed

    def reset(self, context: PlannerContext) -> None:
        self.dt = context.dt

    def plan(self, obs: Observation) -> Trajectory:
        v = self.speed if self.speed is not None else float(obs.ego_state[0])
        t = np.arange(int(round(PLAN_HORIZON_S / self.dt)) + 1) * self.dt
        x = v * t
        # follow the route centreline nearest to the ego: interpolate its lateral position ahead
        pts = obs.route_lanes[obs.route_mask, :, :2].reshape(-1, 2)
        ahead = pts[pts[:, 0] > -5.0]
        if len(ahead) >= 2:
            near = ahead[np.abs(ahead[:, 1]) < 2.5]
            near = near[np.argsort(near[:, 0])] if len(near) >= 2 else np.array([[0.0, 0.0], [1.0, 0.0]])
            y = np.interp(x, near[:, 0], near[:, 1])
        else:
            y = np.zeros_like(x)
        heading = np.arctan2(np.gradient(y), np.maximum(np.gradient(x), 1e-3))
        return Trajectory(t=t, x=x, y=y, heading=heading, frame="ego", speed=np.full_like(t, v))
