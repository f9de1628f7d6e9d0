"""How a scripted vehicle moves: its actions (scenarios.openscenario.script) stepped into box-centre poses.

Non-reactive, like nuPlan's log replay: a vehicle follows its timed trajectory where it has one; else a
default controller keeps it on its lane at its speed (following the straightest successor), with speed
actions changing the speed and lane changes shifting it sideways, each with its transition shape. Poses
are computed here and only placed into SUMO by the caller (sumo_bridge.external.place, the way a
recorded background is placed): nothing here talks to SUMO, so it is testable without it.
Frames: script poses are in the OpenDRIVE frame at the entity's reference point; `offset` (the imported
net's netOffset) moves them into the net frame and the bounding-box centre offset moves them to box centres.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from networks.errors import UserError
from networks.lanemap import LaneMap

from .script import Action, Entity, Pose

LaneOf = Callable[[str], int]  # the lane an entity is on now (-1: none), for relative lane changes


def shape(kind: str, u: float) -> float:
    """Transition progress 0..1 of a dynamics shape at normalised time u."""
    u = min(max(u, 0.0), 1.0)
    if kind == "step":
        return 1.0
    if kind == "cubic":
        return u * u * (3.0 - 2.0 * u)
    if kind == "sinusoidal":
        return 0.5 * (1.0 - math.cos(math.pi * u))
    return u  # linear


def odr_lane_index(lm: LaneMap, lane: int, odr_id: int) -> int:
    """SUMO lane index on `lane`'s edge of an OpenDRIVE lane id, for nets netconvert imported from OpenDRIVE:
    edge '-<road>' holds the right lanes (-1 next to the reference line = the highest index), edge
    '<road>' the left ones (1 = the highest index)."""
    edge = lm.edge_ids[int(lm.edge_of[lane])]
    n = int(lm.lane_index[lm.lanes_of(edge)].max()) + 1
    return n + odr_id if edge.startswith("-") else n - odr_id


def neighbour(lm: LaneMap, lane: int, steps: int) -> int:
    """The lane `steps` to the left (negative: right) on the same edge, or -1."""
    for _ in range(abs(steps)):
        lane = int(lm.left[lane] if steps > 0 else lm.right[lane])
        if lane < 0:
            return -1
    return lane


@dataclass
class _Change:
    steps: int  # lanes to the left (+) or right (-)
    t0: float
    d0: float
    offset: float
    dyn: dict


class ScriptedMotion:
    """One scripted vehicle's pose step by step (box centre, net frame); None where it is not on the road."""

    def __init__(self, entity: Entity, actions: list[Action], lm: LaneMap, dt: float,
                 offset: tuple[float, float] = (0.0, 0.0)):
        self.entity, self.lm, self.dt, self.offset = entity, lm, dt, offset
        self.pending = sorted(actions, key=lambda a: (a.t, a.kind != "teleport"))
        self.present = False
        self.lane, self.s, self.d, self.v = -1, 0.0, 0.0, 0.0
        self.heading = 0.0
        self.xy = (0.0, 0.0)  # reference point, net frame
        self.speed_act: tuple[float, float, float, dict] | None = None  # (t0, v0, target, dynamics)
        self.change: _Change | None = None
        self.traj: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None  # t, x, y, h (net frame)
        self._traj_fresh = False

    # ---- actions ------------------------------------------------------------------------------
    def _net(self, p: Pose) -> tuple[float, float]:
        return p.x + self.offset[0], p.y + self.offset[1]

    def _put(self, p: Pose) -> None:
        self.xy, self.heading, self.present = self._net(p), p.h, True
        self._relocate()

    def _relocate(self) -> None:
        """Lane, s and d of the current reference point (after a teleport or a trajectory)."""
        xy = np.array([self.xy])
        lane = int(self.lm.match(xy, np.array([self.heading]))[0])
        self.lane = lane
        if lane >= 0:
            s, d = self.lm.frenet(xy, np.array([lane]))
            self.s, self.d = float(s[0]), float(d[0])

    def _start(self, a: Action, t: float, lane_of: LaneOf) -> None:
        if a.kind in ("teleport", "add"):
            self._put(a.data["pose"])
        elif a.kind == "delete":
            self.present = False
        elif a.kind == "speed":
            self.speed_act = (t, self.v, float(a.data["target"]), a.data)
            self.v = self._speed(t)  # a step holds from now on
        elif a.kind == "trajectory":
            xy = np.array([self._net(p) for p in a.data["poses"]])
            h = np.unwrap([p.h for p in a.data["poses"]])
            self.traj = (np.asarray(a.data["t"], float), xy[:, 0], xy[:, 1], h)
            self._traj_fresh = True
        elif a.kind == "lane_change":
            self._lane_change(a, t, lane_of)

    def _lane_change(self, a: Action, t: float, lane_of: LaneOf) -> None:
        if self.lane < 0:
            return
        data = a.data
        if "lane" in data:
            steps = odr_lane_index(self.lm, self.lane, int(data["lane"])) - int(self.lm.lane_index[self.lane])
        else:
            ref = self.lane if data["ref"] == self.entity.name else lane_of(data["ref"])
            if ref < 0:
                raise UserError(f"LaneChangeAction of {self.entity.name}: its reference {data['ref']} is on no lane")
            target = neighbour(self.lm, int(ref), int(data["relative"]))
            here = int(self.lm.lane_index[self.lane])
            steps = (int(self.lm.lane_index[target]) - here) if target >= 0 else int(data["relative"])
        self.change = _Change(steps, t, self.d, float(data.get("offset", 0.0)), data)

    # ---- stepping -----------------------------------------------------------------------------
    def _speed(self, t: float) -> float:
        if self.speed_act is None:
            return self.v
        t0, v0, target, dyn = self.speed_act
        if dyn["dimension"] == "rate":
            step = dyn["value"] * (t - t0)
            return target if abs(target - v0) <= step else v0 + math.copysign(step, target - v0)
        span = dyn["value"]
        u = 1.0 if span <= 0 else (t - t0) / span
        return v0 + (target - v0) * shape(dyn["shape"], u)

    def _target_d(self) -> float | None:
        """Lateral offset of the target lane's centre from the current lane, where the current lane has it."""
        c = self.change
        target = neighbour(self.lm, self.lane, c.steps)
        if target < 0:
            return None
        lm = self.lm
        xy, _ = lm.to_xy(np.array([self.lane]), np.array([self.s]), np.zeros(1))
        st, _ = lm.frenet(xy, np.array([target]))
        xt, _ = lm.to_xy(np.array([target]), st, np.array([c.offset]))
        _, d = lm.frenet(xt, np.array([self.lane]))
        return float(d[0])

    def _lateral(self, t: float) -> float:
        c = self.change
        target = self._target_d()
        if target is None:
            return self.d
        dyn = c.dyn
        if dyn["dimension"] == "rate":  # lateral speed m/s
            span = abs(target - c.d0) / max(dyn["value"], 1e-6)
        else:
            span = dyn["value"]
        u = 1.0 if span <= 0 else (t - c.t0) / span
        d = c.d0 + (target - c.d0) * shape(dyn["shape"], u)
        if u >= 1.0:  # done: the target lane becomes the vehicle's lane
            lane = neighbour(self.lm, self.lane, c.steps)
            xy, _ = self.lm.to_xy(np.array([self.lane]), np.array([self.s]), np.array([d]))
            s, dd = self.lm.frenet(xy, np.array([lane]))
            self.lane, self.s, self.change = lane, float(s[0]), None
            return float(dd[0])
        return d

    def _follow_lane(self, t: float) -> None:
        lm = self.lm
        v = self._speed(t)
        self.s += 0.5 * (v + self.v) * self.dt
        self.v = v
        while self.lane >= 0 and self.s > lm.length[self.lane]:
            nxt = [int(j) for j in lm.successors[self.lane]]
            self.s -= float(lm.length[self.lane])
            self.lane = min(nxt, key=lambda j: lm.continuation_cost(self.lane, j)) if nxt else -1
        if self.lane < 0:  # the road ends: the vehicle leaves
            self.present = False
            return
        d_prev = self.d
        self.d = self._lateral(t) if self.change is not None else self.d
        xy, h = lm.to_xy(np.array([self.lane]), np.array([self.s]), np.array([self.d]))
        self.xy = (float(xy[0, 0]), float(xy[0, 1]))
        self.heading = float(np.asarray(h).ravel()[0]) + math.atan2(self.d - d_prev, max(v * self.dt, 1e-3))

    def _on_trajectory(self, t: float) -> bool:
        tt, x, y, h = self.traj
        if t > tt[-1] + 1e-9:  # it ends: the default controller goes on from its last pose and speed
            self.traj = None
            self._relocate()
            return False
        prev = self.xy
        self.xy = (float(np.interp(t, tt, x)), float(np.interp(t, tt, y)))
        self.heading = float(np.interp(t, tt, h))
        if self._traj_fresh:  # an initial speed stands, else the first segment's (SUMO's Euler step: v_k
            if self.v <= 0.0:  # moves p_k-1 to p_k, so later speeds are backward differences)
                self.v = math.hypot(x[1] - x[0], y[1] - y[0]) / max(tt[1] - tt[0], 1e-6)
            self._traj_fresh = False
        else:
            self.v = math.hypot(self.xy[0] - prev[0], self.xy[1] - prev[1]) / self.dt
        self.present = True
        return True

    def step(self, t: float, lane_of: LaneOf = lambda name: -1) -> tuple[float, float, float, float] | None:
        """Box-centre (x, y, heading, speed) at time t (called once per step, t increasing), or None."""
        first = self.present
        while self.pending and self.pending[0].t <= t + 1e-9:
            a = self.pending.pop(0)
            self._start(a, t, lane_of)
            if a.kind in ("teleport", "add"):
                first = False
        if self.traj is not None and self.traj[0][0] <= t + 1e-9:
            if not self._on_trajectory(t) and self.present:
                self._follow_lane(t)
        elif self.present and first:
            self._follow_lane(t)
        if not self.present:
            return None
        cx, cy = self.entity.center
        c, s = math.cos(self.heading), math.sin(self.heading)
        return (self.xy[0] + c * cx - s * cy, self.xy[1] + s * cx + c * cy, self.heading, max(self.v, 0.0))
