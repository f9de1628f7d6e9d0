"""Start a sampled row where the vehicle is: the model's first waypoints can be metres off.

The x0 loss weighs every future step alike, so a sample is accurate over seconds but its first waypoint
(0.1 s ahead) can sit anywhere within about a metre of where the vehicle will be (measured on held-out
data: median 0.59 m, p90 1.42 m for the DiT ego row, against 6 mm in the data). A tracker asked to be
there in 0.1 s lurches; the shift fades out so the rest of the sample is kept.
"""
from __future__ import annotations

import numpy as np

from sumo_bridge.trajectory import Trajectory

STITCH_S = 3.0  # the start offset of a sampled row fades out over this horizon


def stitch(row: np.ndarray, current: np.ndarray, dt: float, fade_s: float = STITCH_S) -> np.ndarray:
    """Shift a sampled row [T, 4] so it starts where the vehicle is and goes, fading the shift out.

    The model's neighbour rows are accurate over seconds but can be metres off at the first waypoint
    (the x0 loss weighs every step alike); a tracked vehicle must not be asked to jump there.
    `current`: the vehicle's observed features (x, y, cos, sin, vx, vy, ...) in the same frame.
    """
    first = current[:2] + dt * current[4:6]
    w = np.clip(1.0 - np.arange(len(row)) * dt / fade_s, 0.0, 1.0)[:, None]
    out = row.copy()
    out[:, :2] += w * (first - row[0, :2])
    d = np.diff(np.vstack([current[None, :2], out[:, :2]]), axis=0)
    h = forward_headings(d, np.arctan2(row[:, 3], row[:, 2]), float(np.arctan2(current[3], current[2])))
    out[:, 2], out[:, 3] = np.cos(h), np.sin(h)
    return out


def forward_headings(steps: np.ndarray, sampled: np.ndarray, start: float, min_step: float = 0.05) -> np.ndarray:
    """Headings [T] along position steps [T, 2] of a vehicle that never reverses.

    A step shorter than min_step takes the sampled heading (standing still). A heading that points backward (more
    than 90 deg from the one before it) is replaced by that one: the vehicle waits, it does not turn round. Such
    steps come from guidance that slows a vehicle hard (a velocity-level step can push a waypoint back: the
    crossing adversary, told to give way at 8 m/s, stopped at once 0.2 m behind its first waypoint) and from the
    fading shift above: read as directions they flipped the plan's heading by pi, the tracker's feed-forward
    steered to full lock, and the vehicle spun (docs/results.md, intersections).
    """
    h = np.arctan2(steps[:, 1], steps[:, 0])
    slow = np.hypot(steps[:, 0], steps[:, 1]) < min_step
    h = np.where(slow, sampled, h)
    if not np.any(np.cos(h - np.concatenate([[start], h[:-1]])) < 0.0):
        return h  # the common case, vectorised: no heading turns round
    out, before = h.copy(), start
    for k in range(len(h)):
        if np.cos(h[k] - before) < 0.0:
            out[k] = before
        before = out[k]
    return out


def hand_over(new: Trajectory, old: Trajectory, age: float, fade_s: float) -> Trajectory:
    """The new world-frame plan, starting along the plan in force (made `age` s ago) and fading into the new one
    over `fade_s` (weight on the old plan 1 - t / fade_s).

    A vehicle replanned every 0.2 s from fresh samples is told a slightly different speed each time; tracked,
    those steps are jerk that no driver shows (measured: an unguided model-driven adversary's jerk term was
    2-3x its SUMO noise floor at 0.2 s replanning, less at 0.5 s). Handing over keeps the motion continuous
    across plans and leaves where the new plan goes beyond `fade_s` untouched."""
    if fade_s <= 0 or old is None:
        return new
    t = np.asarray(new.t, float)
    told = np.asarray(old.t, float) - age
    w = np.clip(1.0 - t / fade_s, 0.0, 1.0)
    ox, oy = np.interp(t, told, old.x), np.interp(t, told, old.y)
    nh = np.asarray(new.heading, float)
    oh = np.interp(t, told, np.unwrap(np.asarray(old.heading, float)))
    dh = np.angle(np.exp(1j * (oh - nh)))  # the old heading taken within pi of the new one
    return Trajectory(t, w * ox + (1 - w) * np.asarray(new.x), w * oy + (1 - w) * np.asarray(new.y), nh + w * dh,
                      new.frame, None)
