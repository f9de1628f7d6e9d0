"""World <-> local frame transforms: the one place a pose frame's rotation and translation are written.

A frame is an origin (x, y, heading): the ego rear axle for observations and plans, a box centre for its
corners, a reference point for tracking errors. The arithmetic functions take the frame's cosine and sine,
so callers that turn many things by one angle compute them once, and they work unchanged on floats, numpy
arrays and torch tensors (the training augmentation turns batches of tensors). The operation order is fixed
here: results are bit-identical wherever the same frame is used.
"""
from __future__ import annotations

from typing import Any

import numpy as np


def rotate_into(x: Any, y: Any, c: Any, s: Any) -> tuple[Any, Any]:
    """Components of a vector (x, y) in a frame turned by the angle of cosine c and sine s (no translation)."""
    return c * x + s * y, -s * x + c * y


def into_frame(x: Any, y: Any, ox: Any, oy: Any, c: Any, s: Any) -> tuple[Any, Any]:
    """World point (x, y) -> the frame at (ox, oy) turned by the angle of cosine c and sine s."""
    return rotate_into(x - ox, y - oy, c, s)


def out_of_frame(x: Any, y: Any, ox: Any, oy: Any, c: Any, s: Any) -> tuple[Any, Any]:
    """Frame point (x, y) -> world, for the frame at (ox, oy) turned by the angle of cosine c and sine s."""
    return ox + c * x - s * y, oy + s * x + c * y


def vectors_into(v: np.ndarray, c: Any, s: Any) -> np.ndarray:
    """Vectors [..., 2] -> their components in a frame turned by the angle of cosine c and sine s."""
    return np.stack(rotate_into(v[..., 0], v[..., 1], c, s), axis=-1)


def points_into(xy: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """World points [..., 2] -> the frame of origin (x, y, heading)."""
    return vectors_into(np.asarray(xy, float) - origin[:2], np.cos(origin[2]), np.sin(origin[2]))


def points_out_of(xy: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Points [..., 2] in the frame of origin (x, y, heading) -> world."""
    c, s = np.cos(origin[2]), np.sin(origin[2])
    return np.stack(out_of_frame(xy[..., 0], xy[..., 1], origin[0], origin[1], c, s), axis=-1)


def affine_into(origin: np.ndarray) -> list[float]:
    """The world -> frame transform of origin (x, y, heading) as shapely's affine matrix [a, b, d, e, xoff, yoff]
    (for whole geometries: shapely.affinity.affine_transform)."""
    c, s = np.cos(origin[2]), np.sin(origin[2])
    return [c, s, -s, c, -(c * origin[0] + s * origin[1]), s * origin[0] - c * origin[1]]
