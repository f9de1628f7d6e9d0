"""Oriented boxes, vectorised: corners and pairwise overlap by the separating-axis test."""
from __future__ import annotations

import numpy as np

from .frames import out_of_frame

_UNIT = np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]])  # front-left, rear-left, rear-right, front-right


def box_corners(x, y, heading, length, width) -> np.ndarray:
    """Corners [..., 4, 2] of boxes centred at (x, y); order front-left, rear-left, rear-right, front-right."""
    x, y, heading, length, width = np.broadcast_arrays(*map(np.asarray, (x, y, heading, length, width)))
    c, s = np.cos(heading)[..., None], np.sin(heading)[..., None]
    lx = _UNIT[:, 0] * length[..., None]
    ly = _UNIT[:, 1] * width[..., None]
    return np.stack(out_of_frame(lx, ly, x[..., None], y[..., None], c, s), axis=-1)


def _axes(corners: np.ndarray) -> np.ndarray:
    """The two edge normals [..., 2, 2] of each box."""
    e = np.stack([corners[..., 0, :] - corners[..., 1, :], corners[..., 0, :] - corners[..., 3, :]], axis=-2)
    return e / np.maximum(np.linalg.norm(e, axis=-1, keepdims=True), 1e-12)


def boxes_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[N, M] bool: does box a[i] overlap box b[j]? a: [N, 4, 2], b: [M, 4, 2]."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    axes = np.concatenate(
        [np.broadcast_to(_axes(a)[:, None], (len(a), len(b), 2, 2)), np.broadcast_to(_axes(b)[None], (len(a), len(b), 2, 2))],
        axis=2,
    )  # [N, M, 4, 2]
    pa = np.einsum("nkd,nmad->nmak", a, axes)  # [N, M, 4 axes, 4 corners]
    pb = np.einsum("mkd,nmad->nmak", b, axes)
    separated = (pa.max(-1) < pb.min(-1)) | (pb.max(-1) < pa.min(-1))
    return ~separated.any(-1)
