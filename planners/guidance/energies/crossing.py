"""The intersection adversary: reach the point where its lane path crosses the ego's just before the ego
does, driving its own lane - it takes its right of way late, or runs an amber light, instead of being
pulled across the junction towards the ego (the TTC energy's pull left the lane: adversary at fault in
50-67 % of the intersection scenes, realism deviation 0.76-0.88).

Once per plan (`update`): the crossing point c of the agent's lane path with the ego's (SceneMap.path_of /
ego_lane, both the straightest walks the miner used to choose it), the ego's arrival there at its current
speed, t_e = (s_ego(c) - s_ego(0)) / max(v_ego, v_min), and the step k* = round(t_e / dt) - lead.
E = |p_agent(k*) - c|^2 / scale^2, moved along the agent's own path only (base.along_path) and stepped in
velocities (order 1): it speeds up or slows down, it does not swerve. Off for good once the agent has reached
c (or no crossing lies ahead any more), and for a plan where k* < 1 (the ego is there first). `OwnLane` keeps the agent on its lane path laterally.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
import torch
from shapely.geometry import LineString

from ..geometry import LineTensors
from .base import GuidanceScene, along_path
from .lane_change import lateral_deviation, ramp_weights

ARRIVED_M = 2.5  # the agent's centre this close before the crossing: it is there


def _cumulative(line: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])


def _arc_at(line: np.ndarray, point: np.ndarray) -> float:
    """Arc length along a polyline [P, 2] of the point's nearest foot."""
    a, u = line[:-1], np.diff(line, axis=0)
    t = np.clip(((point - a) * u).sum(-1) / np.maximum((u ** 2).sum(-1), 1e-12), 0.0, 1.0)
    d = np.linalg.norm(a + t[:, None] * u - point, axis=1)
    j = int(np.argmin(d))
    return float(_cumulative(line)[j] + t[j] * np.linalg.norm(u[j]))


def _lanes(path: LineTensors | None) -> tuple[int, ...]:
    """The network lanes of last plan's lane path: path_of keeps them while the agent is on them."""
    return () if path is None else path.lanes


def first_crossing(agent_line: np.ndarray, ego_line: np.ndarray, s_agent: float, s_ego: float
                   ) -> tuple[np.ndarray, float, float] | None:
    """(point, agent arc length, ego arc length) of the first point where the agent's path meets the ego's ahead
    of both (arc lengths beyond s_agent / s_ego), None if they do not meet."""
    meet = LineString(agent_line).intersection(LineString(ego_line))
    if meet.is_empty:
        return None
    pts = np.concatenate([np.asarray(g.coords)[:, :2] for g in shapely.get_parts(meet)])
    best = None
    for p in pts:
        sa, se = _arc_at(agent_line, p), _arc_at(ego_line, p)
        if sa > s_agent + 0.5 and se > s_ego + 0.5 and (best is None or sa < best[1]):
            best = (p, sa, se)
    return best


@dataclass
class CrossingTime:
    agent: int
    lead: int = 10  # steps the agent is at the crossing before the ego
    scale: float = 5.0  # m: the distance that costs 1
    v_min: float = 2.0  # m/s: the slowest ego speed the arrival is estimated with
    order = 1  # a function of the agent's speed profile: the samplers step in velocities
    tangential = True  # ... along its own path (base.along_path)
    _target: tuple[int, torch.Tensor] | None = field(default=None, init=False, repr=False)
    _seen: bool = field(default=False, init=False, repr=False)  # a crossing ahead was found once
    _path: LineTensors | None = field(default=None, init=False, repr=False)  # the lane path of the last update
    passed: bool = field(default=False, init=False)

    @property
    def rows(self) -> tuple[int, ...]:
        return (self.agent,)

    @property
    def active(self) -> bool:
        return self._target is not None

    def reset(self) -> None:
        self._target, self._seen, self.passed, self._path = None, False, False, None

    def update(self, scene: GuidanceScene) -> None:
        self._target = None
        if self.passed:
            return
        smap = scene.require_map("crossing")
        if smap.path_of is None:
            raise ValueError("the crossing energy needs the network's lanes (a LaneMap), not an observation's")
        cur = scene.current[self.agent].detach().double().numpy()
        path = self._path = smap.path_of(cur[:2], float(np.arctan2(cur[3], cur[2])), _lanes(self._path))
        if path is None:
            return
        agent_line = path.points[0].double().numpy()
        ego_line = smap.ego_lane.points[0].double().numpy()
        s_agent, s_ego = _arc_at(agent_line, cur[:2]), _arc_at(ego_line, np.zeros(2))
        meet = first_crossing(agent_line, ego_line, s_agent, s_ego)
        if self._seen and (meet is None or meet[1] - s_agent < ARRIVED_M):
            self.passed = True  # it has reached the crossing (or gone past): the timing is done
            return
        if meet is None:
            return
        point, _sa, se = meet
        self._seen = True
        v_ego = max(float(scene.speed[0]), self.v_min)
        k = int(round((se - s_ego) / v_ego / scene.dt)) - self.lead
        if k >= 1:
            self._target = (k, torch.as_tensor(point))

    def __call__(self, traj: torch.Tensor, scene: GuidanceScene) -> torch.Tensor:
        if self._target is None:
            return traj.new_zeros(traj.shape[0])
        k, point = self._target
        k = min(k, traj.shape[2])
        moved = along_path(traj, scene, [self.agent])[:, self.agent, k - 1, :2]
        return ((moved - point.to(traj)) ** 2).sum(-1) / self.scale ** 2


@dataclass
class OwnLane:
    """The agent's squared lateral offset from its own lane path (the lane energy of the ego, for any row)."""

    agent: int
    ramp_s: float = 1.0
    _path: LineTensors | None = field(default=None, init=False, repr=False)  # the lane path of the last update

    @property
    def rows(self) -> tuple[int, ...]:
        return (self.agent,)

    @property
    def active(self) -> bool:
        return True

    def update(self, scene: GuidanceScene) -> None:
        smap = scene.require_map("own_lane")
        if smap.path_of is None:
            raise ValueError("the own_lane energy needs the network's lanes (a LaneMap), not an observation's")
        cur = scene.current[self.agent].detach().double().numpy()
        self._path = smap.path_of(cur[:2], float(np.arctan2(cur[3], cur[2])), _lanes(self._path))

    def reset(self) -> None:
        self._path = None

    def __call__(self, traj: torch.Tensor, scene: GuidanceScene) -> torch.Tensor:
        path = self._path
        if path is None:
            return traj.new_zeros(traj.shape[0])
        w = ramp_weights(traj.shape[2], scene.dt, self.ramp_s, traj.dtype)
        return (lateral_deviation(traj[:, self.agent, :, :2], path.to(traj.dtype)) ** 2 * w).mean(-1)
