"""Lane-bound adversary plans: the model's speed profile, driven along the vehicle's own lane path.

At a junction the model's row for a crossing car hops between modes from one plan to the next - straight on, a
turn, a stop and a U-turn: it predicts a neighbour whose route it does not know - and the tracked car steering
after them left the lanes in 10 of the library's 21 intersection runs (SUMO then had it on no lane), its lateral
acceleration the largest term of its realism deviation. The intersection adversary's test is its timing (it takes
its right of way late, it runs the amber), not its path: bound to its lane path it keeps the plan's progress along
the plan's own heading (never backwards: a step back makes it wait) and drives it along the lanes it is on, the
offset it has from their centreline fading out as a stitched plan's does.
"""
from __future__ import annotations

import numpy as np

from networks.lanemap import LaneMap
from planners.diffusion.stitch import STITCH_S, forward_headings
from sumo_bridge.trajectory import Trajectory

PATH_AHEAD_M = 250.0  # the lane path walked ahead of the vehicle: more than 8 s at any urban speed


def lane_path_of(lm: LaneMap, x: float, y: float, heading: float, keep: tuple[int, ...] = ()) -> tuple[int, ...]:
    """The lanes a vehicle at this world pose drives on: its lane (one of `keep` while it is still on it) and the
    straightest successors (the walk the crossing energy and the adversary's selection take); () on no lane."""
    lane = lm.match_keeping(np.array([x, y]), heading, keep)
    return () if lane < 0 else tuple(lm.route_path(lane, PATH_AHEAD_M))


def bind_to_lanes(plan: Trajectory, lm: LaneMap, lanes: tuple[int, ...], fade_s: float = STITCH_S) -> Trajectory:
    """A world-frame plan [H] (box centres, the vehicle's pose first, on lanes[0]) driven along the lanes: each
    step advances by its length along the plan's heading before it (>= 0), the start's offset from the centreline
    fades out over fade_s; headings follow the path (forward_headings: a vehicle that waits keeps its heading)."""
    xy = np.stack([plan.x, plan.y], -1)
    s0, d0 = (float(v[0]) for v in lm.frenet(xy[:1], np.array([lanes[0]])))
    step = np.diff(xy, axis=0)
    ahead = np.maximum(0.0, step[:, 0] * np.cos(plan.heading[:-1]) + step[:, 1] * np.sin(plan.heading[:-1]))
    s = s0 + np.concatenate([[0.0], np.cumsum(ahead)])
    chain = np.asarray(lanes, dtype=np.intp)
    ends = np.cumsum(lm.length[chain])
    j = np.minimum(np.searchsorted(ends, s, side="right"), len(chain) - 1)  # the last lane runs on straight
    fade = np.clip(1.0 - (plan.t - plan.t[0]) / fade_s, 0.0, 1.0) * d0
    pts, along = lm.to_xy(chain[j], s - (ends[j] - lm.length[chain[j]]), fade)
    pts[0] = xy[0]
    head = forward_headings(np.diff(pts, axis=0), along[1:], float(plan.heading[0]))
    heading = np.unwrap(np.concatenate([[plan.heading[0]], head]))
    return Trajectory(t=plan.t.copy(), x=pts[:, 0], y=pts[:, 1], heading=heading, frame=plan.frame)
