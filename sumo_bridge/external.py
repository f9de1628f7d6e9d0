"""Vehicles driven from Python (the ego, later the adversary), pushed into SUMO every step.

SUMO's own control is switched off; each step the speed is set and the pose is placed with
moveToXY, so SUMO's followers react to it. A moveToXY vehicle occupies exactly one lane in SUMO's
eyes and gets no shadow lane (SUMO 1.28, the blind spot: tests/test_blind_spot.py), so while its body
straddles a lane boundary a ghost vehicle, as wide as the overlap, occupies the second lane.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from networks.lanemap import LaneMap

from .geometry import box_corners
from .session import GHOST_PREFIX
from .vehicle import VehicleParams, center_to_front, yaw_to_sumo_angle

MIN_GHOST_OVERLAP = 0.15  # m of body across the boundary before the neighbour lane is told


@dataclass
class Pose:
    """Box centre pose and motion of an external vehicle."""

    x: float
    y: float
    heading: float
    speed: float
    accel: float = 0.0


def place(api, vid: str, pose: Pose, length: float) -> None:
    """Put a vehicle whose SUMO control is off at a box-centre pose with its speed, for the coming step."""
    v = api.vehicle
    fx, fy = center_to_front(pose.x, pose.y, pose.heading, length)
    v.setSpeed(vid, max(pose.speed, 0.0))
    v.setPreviousSpeed(vid, max(pose.speed, 0.0), pose.accel)
    v.moveToXY(vid, "", -1, float(fx), float(fy), float(yaw_to_sumo_angle(pose.heading)), 2, 100.0)


def detach(api, vid: str) -> tuple[int, int]:
    """Switch SUMO's own speed and lane-change control off for `vid`; returns the modes it had."""
    modes = api.vehicle.getSpeedMode(vid), api.vehicle.getLaneChangeMode(vid)
    api.vehicle.setSpeedMode(vid, 0)
    api.vehicle.setLaneChangeMode(vid, 0)
    return modes


class ExternalVehicle:
    def __init__(self, api, vid: str, route_id: str, type_id: str, params: VehicleParams, lanemap: LaneMap,
                 ghosts: bool = True):
        self.api, self.id, self.route_id, self.type_id = api, vid, route_id, type_id
        self.ghosts = ghosts  # False only to demonstrate SUMO's blind spot
        self.params, self.lanemap = params, lanemap
        self.ghost_id = GHOST_PREFIX + vid
        self.ghost_active = False
        self._modes: tuple[int, int] | None = None  # SUMO's own modes of a taken-over vehicle
        self._pushed = False
        self.gone = ""  # why we took it out of the simulation ("" while it is in)

    def detach(self, vid: str) -> None:
        modes = detach(self.api, vid)
        if vid == self.id:
            self._modes = modes

    def release(self, keep_speed: float | None = None) -> None:
        """Hand the vehicle back to SUMO's own driving from where it was last put (its ghost goes).

        `keep_speed`: SUMO holds this speed (braking below it only where its safety checks demand) instead
        of its car-following model choosing one."""
        v = self.api.vehicle
        if self.ghost_active:
            v.remove(self.ghost_id)
            self.ghost_active = False
        speed_mode, lane_change_mode = self._modes or (31, 1621)  # SUMO's defaults
        v.setSpeed(self.id, -1.0 if keep_speed is None else max(float(keep_speed), 0.0))
        v.setSpeedMode(self.id, speed_mode)
        v.setLaneChangeMode(self.id, lane_change_mode)

    def push(self, pose: Pose) -> None:
        """Place the vehicle (and its ghost) for the coming SUMO step.

        Where SUMO has it on no lane since the last placement, it is taken out instead (`gone` says why): SUMO's
        next step crashed the process on such a vehicle (SIGSEGV in libsumo.simulationStep, docs/results.md)."""
        if self.gone:
            return
        if self._pushed and self.api.vehicle.getLaneID(self.id) == "":
            self.remove()
            self.gone = "SUMO placed it on no lane"
            return
        self._pushed = True
        self._move(self.id, pose.x, pose.y, pose.heading, pose.speed, pose.accel, self.params.length)
        if self.ghosts:
            self._update_ghost(pose)

    def _move(self, vid: str, cx: float, cy: float, heading: float, speed: float, accel: float, length: float) -> None:
        place(self.api, vid, Pose(cx, cy, heading, speed, accel), length)

    def straddle(self, pose: Pose) -> tuple[int, float, np.ndarray]:
        """(neighbour lane, overlap width m, ghost centre xy) while the body crosses a boundary, else (-1, 0, None)."""
        lm = self.lanemap
        lane = int(lm.match(np.array([[pose.x, pose.y]]), np.array([pose.heading]))[0])
        if lane < 0:
            return -1, 0.0, None
        corners = box_corners(pose.x, pose.y, pose.heading, self.params.length, self.params.width)
        s, d = lm.frenet(np.vstack([[pose.x, pose.y], corners]), np.full(5, lane))
        half = 0.5 * lm.width[lane]
        left_over, right_over = d[1:].max() - half, -d[1:].min() - half
        if left_over >= right_over and left_over > MIN_GHOST_OVERLAP and lm.left[lane] >= 0:
            side, neighbour, overlap = 1.0, int(lm.left[lane]), float(left_over)
        elif right_over > MIN_GHOST_OVERLAP and lm.right[lane] >= 0:
            side, neighbour, overlap = -1.0, int(lm.right[lane]), float(right_over)
        else:
            return -1, 0.0, None
        xy, _ = lm.to_xy(np.array([lane]), s[:1], np.array([side * (half + 0.5 * overlap)]))
        return neighbour, overlap, xy[0]

    def _update_ghost(self, pose: Pose) -> None:
        lane, overlap, xy = self.straddle(pose)
        v = self.api.vehicle
        if lane < 0:
            if self.ghost_active:
                v.remove(self.ghost_id)
                self.ghost_active = False
            return
        if not self.ghost_active:
            v.add(self.ghost_id, self.route_id, typeID=self.type_id, depart="now")
            self.detach(self.ghost_id)
            v.setColor(self.ghost_id, (128, 128, 128, 120))
            self.ghost_active = True
        v.setWidth(self.ghost_id, max(overlap, 0.2))
        self._move(self.ghost_id, xy[0], xy[1], pose.heading, pose.speed, pose.accel, self.params.length)

    def remove(self) -> None:
        v = self.api.vehicle
        for vid in (self.id, self.ghost_id):
            if vid in v.getIDList():
                v.remove(vid)
        self.ghost_active = False
