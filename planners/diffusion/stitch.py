"""Start a sampled row where the vehicle is: the model's first waypoints can be metres off.

The x0 loss weighs every future step alike, so a sample is accurate over seconds but its first waypoint
(0.1 s ahead) can sit anywhere within about a metre of where the vehicle will be (measured on held-out
data: median 0.59 m, p90 1.42 m for the DiT ego row, against 6 mm in the data). A tracker asked to be
there in 0.1 s lurches; the shift fades out so the rest of the sample is kept.
"""
from __future__ import annotations

import numpy as np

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
    h = np.arctan2(d[:, 1], d[:, 0])
    slow = np.hypot(d[:, 0], d[:, 1]) < 0.05  # standing still: keep the sampled heading
    h = np.where(slow, np.arctan2(row[:, 3], row[:, 2]), h)
    out[:, 2], out[:, 3] = np.cos(h), np.sin(h)
    return out
