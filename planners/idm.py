"""IDM lane-following planner: the first black-box ego.

Follows the centreline of the lane it is in along the route, with the Intelligent Driver Model
against the nearest leader found ahead on that path. Its plan is an IDM rollout over the horizon
with the leader at constant speed, returned in the ego frame. A red light on the path ahead (or an
amber one it can still stop for) is a standing leader at the stop line.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from networks.polyline import Polyline
from networks.signals import RED, YELLOW
from sumo_bridge.observation import Observation
from sumo_bridge.planner import PLAN_HORIZON_S, PlannerContext
from sumo_bridge.trajectory import Trajectory


@dataclass
class IDMParams:
    """nuPlan's IDM agents use headway 1.5 s, min gap 1 m, accel 1.0, decel 2.0
    (nuplan-devkit, idm_agents_observation.yaml)."""

    headway: float = 1.5
    min_gap: float = 2.0
    accel: float = 1.0
    decel: float = 2.0
    delta: float = 4.0
    speed_factor: float = 1.0  # target = speed limit x factor
    target_speed: float | None = None  # fixed target (m/s), overrides the speed limit
    lateral_time: float = 1.5  # s to return onto the lane centre
    amber_decel: float = 3.0  # m/s^2: an amber light is stopped for when this braking stops the ego before the line


def idm_accel(v: float, v0: float, gap: float, dv: float, p: IDMParams) -> float:
    """IDM acceleration; gap = bumper-to-bumper distance, dv = v - v_leader (inf gap: free road).
    Scalars: the rollout is sequential, and Python floats are ~5x cheaper here than numpy scalars."""
    s_star = p.min_gap + max(0.0, v * p.headway + v * dv / (2.0 * math.sqrt(p.accel * p.decel)))
    free = 1.0 - (v / max(v0, 0.1)) ** p.delta
    return p.accel * (free - (s_star / max(gap, 0.1)) ** 2)


def idm_accels(v: np.ndarray, v0: np.ndarray, gap: np.ndarray, dv: np.ndarray, p: IDMParams) -> np.ndarray:
    """`idm_accel` on arrays (broadcasting): for planners that roll out many IDM proposals at once."""
    s_star = p.min_gap + np.maximum(0.0, v * p.headway + v * dv / (2.0 * math.sqrt(p.accel * p.decel)))
    free = 1.0 - (v / np.maximum(v0, 0.1)) ** p.delta
    return p.accel * (free - (s_star / np.maximum(gap, 0.1)) ** 2)


def stop_line_gap(lm, signal_row: np.ndarray, signals: np.ndarray, path: Polyline, s0: float, front: float,
                  lanes: list[int], v: float, amber_decel: float) -> float:
    """Gap from the ego front (`front` m ahead of arc length `s0` of `path`) to the first stop line on `lanes`
    (the path's lanes, the ego's first) whose light says stop: red, or amber while `amber_decel` still stops the
    ego before it. inf: none. `signal_row`: lm.signals.lane_row(lm.n_lanes)."""
    if not len(signals) or len(signals) != len(lm.signals):
        return np.inf
    for lane in lanes[1:]:
        k = signal_row[lane]
        if k < 0:
            continue
        s_line = float(path.project(lm.centerline(lane)[:1])[0][0])
        gap = s_line - s0 - front
        if gap < 0.0:
            continue  # already over this line: clear the junction
        state = signals[k]
        if state == RED or (state == YELLOW and gap >= v * v / (2.0 * amber_decel)):
            return gap
        return np.inf  # the next light lets the ego go; later lights are looked at when nearer
    return np.inf


class IDMPlanner:
    def __init__(self, params: IDMParams = IDMParams(), horizon: float = PLAN_HORIZON_S):
        self.p, self.horizon = params, horizon

    def reset(self, context: PlannerContext) -> None:
        self.ctx = context
        self.lm = context.lanemap
        self.route = set(int(i) for i in context.route_lanes)
        self.signal_row = self.lm.signals.lane_row(self.lm.n_lanes)

    def _path(self, obs: Observation, speed: float) -> tuple[Polyline, float, float, list[int]]:
        """The centreline ahead of the ego's current lane, its speed limit, its width and its lanes."""
        lm, ox, oy, oh = self.lm, *obs.origin
        centre = np.array([[ox + self.ctx.vehicle.center_offset * np.cos(oh),
                            oy + self.ctx.vehicle.center_offset * np.sin(oh)]])
        lane = int(lm.match(centre, np.array([oh]))[0])
        if lane < 0:
            raise RuntimeError("ego is off every lane")
        s_here, _ = lm.frenet(centre, np.array([lane]))
        lanes = lm.route_path(lane, min_length=float(s_here[0]) + speed * self.horizon + 80.0)
        pts = np.vstack([lm.centerline(i) for i in lanes])
        behind = lm.centerline(lanes[0])[:2]
        back = behind[0] - 50.0 * (behind[1] - behind[0]) / max(np.linalg.norm(behind[1] - behind[0]), 1e-9)
        return Polyline(np.vstack([back, pts])), float(lm.speed_limit[lane]), float(lm.width[lane]), lanes

    def plan(self, obs: Observation) -> Trajectory:
        p, dt = self.p, self.ctx.dt
        v = float(obs.ego_state[0])
        path, limit, width, lanes = self._path(obs, v)
        s0, d0 = path.project(obs.origin[None, :2])
        s0, d0 = float(s0[0]), float(d0[0])
        gap, v_lead = self._leader(obs, path, s0, 0.5 * width)
        stop = self._stop_line(obs, path, s0, lanes, v)
        if stop < gap:
            gap, v_lead = stop, 0.0
        n = int(round(self.horizon / dt))
        s, speed = np.empty(n + 1), np.empty(n + 1)
        s[0], speed[0] = s0, v
        lead_pos = s0 + gap
        target = p.target_speed if p.target_speed is not None else limit * p.speed_factor
        sk, vk = s0, v
        for k in range(n):
            a = max(idm_accel(vk, target, lead_pos - sk, vk - v_lead, p), -8.0)
            nv = max(vk + a * dt, 0.0)
            sk = sk + 0.5 * (vk + nv) * dt
            s[k + 1], speed[k + 1], vk = sk, nv, nv
            lead_pos += v_lead * dt
        t = np.arange(n + 1) * dt
        d = d0 * np.exp(-t / p.lateral_time)
        xy, heading = path.at(s, d)
        # heading of the path plus the lateral return, in the world frame
        ds = np.maximum(np.gradient(s), 1e-3)
        heading = heading + np.arctan2(np.gradient(d), ds)
        heading[0] = obs.origin[2]
        return Trajectory(t, xy[:, 0], xy[:, 1], np.unwrap(heading), "world", speed).to_ego(*obs.origin)

    def _stop_line(self, obs: Observation, path: Polyline, s0: float, lanes: list[int], v: float) -> float:
        """Gap from the ego front to the first stop line ahead whose light says stop (inf: none)."""
        return stop_line_gap(self.lm, self.signal_row, obs.signals, path, s0, self.ctx.vehicle.front_length,
                             lanes, v, self.p.amber_decel)

    def _leader(self, obs: Observation, path: Polyline, s0: float, lane_half: float) -> tuple[float, float]:
        """(bumper gap from the ego front, leader speed along the path) of the nearest vehicle ahead in lane."""
        if not obs.neighbor_mask.any():
            return np.inf, 0.0
        now = obs.neighbor_agents_past[obs.neighbor_mask, -1]
        xy_world = obs.to_world(now[:, :2])
        s, d = path.project(xy_world)
        lateral_ok = np.abs(d) < lane_half + 0.5 * now[:, 6] - 0.3
        ahead = s > s0
        cand = np.flatnonzero(lateral_ok & ahead)
        if not len(cand):
            return np.inf, 0.0
        j = cand[np.argmin(s[cand])]
        front = self.ctx.vehicle.front_length
        gap = s[j] - s0 - front - 0.5 * now[j, 7]
        # leader speed along the path: its velocity (ego frame) projected onto its heading
        v_lead = float(np.hypot(now[j, 4], now[j, 5]))
        return float(gap), v_lead
