"""Analytic gradients of the stress adversaries' energies, in numpy: the fast DPS step without autograd.

A guided adversary plan spent most of its time in its energies: a few hundred small torch ops per
guided step, each ~5-8 us of dispatch, recorded for autograd and replayed backwards. The library's adversaries
use few energies - lane change, braking with its keep-in-lane term, the collision guard against bystanders,
in weighted sums and sequences - and their gradients with respect to the guided waypoints have short closed
forms. Here they are, in float64 numpy. Anything else (another energy, a guided row an energy reads but does
not own, a heading gradient) gives None and the sampler takes autograd; the exact sampler always does. The torch
energies stay the reference (tests/test_guidance_fast.py compares the two).
"""
from __future__ import annotations

import numpy as np
import torch

from planners.diffusion.normalise import TRAJ_SCALE, TRAJ_SHIFT

from .composition import Sequence, Weighted
from .energies.base import GuidanceScene
from .energies.braking import Braking
from .energies.collision import CollisionAvoidance, body_reach
from .energies.lane_change import LaneChange, ramp_weights
from .geometry import LineTensors, segment_distances

_SCALE, _SHIFT = TRAJ_SCALE.double().numpy(), TRAJ_SHIFT.double().numpy()


def position_grad(energy, traj: torch.Tensor, scene: GuidanceScene, rows: list[int]) -> torch.Tensor | None:
    """dE/dp [B, R, T, 2] of the energy at traj [B, A, T, >=2] (metres) for the positions of `rows`, or None."""
    g = _grad(energy, traj.detach().double().numpy(), scene, list(rows))
    return None if g is None else torch.from_numpy(g).to(traj.dtype)


def position_step(x0: torch.Tensor, groups, scene: GuidanceScene, rows, lr: float, inner: int = 1,
                  max_step: float | None = 2.0, recompute_heading: bool = True) -> torch.Tensor | None:
    """dps.guidance_step, then common.recompute_headings, in one float64 numpy pass (normalised x0 in and out):
    where every part of the energy (dps.step_groups) has a closed form here and takes a plain position step
    (order 0, not tangential, unsmoothed). Else None: the sampler takes the torch path. Per guided step this
    is a few dozen numpy ops instead of ~150 torch ones, and the same arithmetic to float rounding."""
    if any(order != 0 or tangential for (order, tangential), _ in groups):
        return None
    idx = sorted(set(int(r) for r in rows))
    x = x0.detach().double().numpy() * _SCALE + _SHIFT  # normalise.traj_from_model
    T = x.shape[2]
    for _ in range(inner):
        delta = np.zeros((x.shape[0], len(idx), T, 2))
        for _key, part in groups:
            g = _grad(part, x, scene, idx)
            if g is None:
                return None
            d = -lr * T * g  # common.explicit_step, order 0
            if max_step is not None:
                d *= np.minimum(max_step / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12), 1.0)
            delta += d
        x[:, idx, :, :2] += delta
    if recompute_heading:
        r = list(rows)
        x[:, r, :, 2:4] = row_headings(x, scene.arrays()["current"], r)
    return torch.from_numpy((x - _SHIFT) / _SCALE).to(x0.dtype)


def _grad(energy, x: np.ndarray, scene: GuidanceScene, rows: list[int]) -> np.ndarray | None:
    if isinstance(energy, Weighted):
        total = np.zeros((x.shape[0], len(rows), x.shape[2], 2))
        for w, term in energy.terms:
            g = _grad(term, x, scene, rows)
            if g is None:
                return None
            total += w * g
        return total
    if isinstance(energy, Sequence):
        return _grad(energy.stages[energy.stage], x, scene, rows)
    fn = GRADIENTS.get(type(energy))
    return None if fn is None else fn(energy, x, scene, rows)


def _own_row(agent: int, x: np.ndarray, rows: list[int], g_agent: np.ndarray | None) -> np.ndarray:
    """[B, R, T, 2] with the agent's gradient in its row (an energy of one row has none for the others)."""
    out = np.zeros((x.shape[0], len(rows), x.shape[2], 2))
    if g_agent is not None and agent in rows:
        out[:, rows.index(agent)] = g_agent
    return out


def lateral(points: np.ndarray, lane: LineTensors) -> tuple[np.ndarray, np.ndarray]:
    """Signed offsets [...] of points [..., 2] from the first polyline of `lane` (ends run on straight, as
    geometry.project(extend=True)) and their gradients, the unit left normals of the nearest segments [..., 2]."""
    tab = lane.segment_table(True)
    (A, U), uu = tab.flat, tab.search[2]
    p = points.reshape(-1, 2)
    j = segment_distances(tab, p)[:, 0].argmin(-1)  # polyline 0's segments come first in the flat table
    u, a, norm = U[j], A[j], np.sqrt(uu[j])
    normal = np.stack([-u[:, 1], u[:, 0]], -1) / norm[:, None]
    lat = ((p - a) * normal).sum(-1)
    return lat.reshape(points.shape[:-1]), normal.reshape(points.shape)


def lane_change_grad(e: LaneChange, x: np.ndarray, scene: GuidanceScene, rows: list[int]) -> np.ndarray:
    """E = mean_k w_k lat_k^2  ->  dE/dp_k = 2 w_k lat_k n_k / T."""
    if not e.active:
        return _own_row(e.agent, x, rows, None)
    T = x.shape[2]
    lat, n = lateral(x[:, e.agent, :, :2], scene.require_map("lane_change").ego_lane)
    w = ramp_weights(T, scene.dt, e.ramp_s, torch.float64).numpy() if e.ramp_s > 0 else np.ones(T)
    return _own_row(e.agent, x, rows, (2.0 * w * lat / T)[..., None] * n)


def braking_grad(e: Braking, x: np.ndarray, scene: GuidanceScene, rows: list[int]) -> np.ndarray:
    """E = mean_k r_k^2 (r = s - s*, relu'd unless hold) + keep_in_lane mean_k lat_k^2, s = (p_k - p_0).h0."""
    if not e.active:
        return _own_row(e.agent, x, rows, None)
    T = x.shape[2]
    cur = scene.arrays()["current"][e.agent]
    h = cur[2:4] / max(float(np.linalg.norm(cur[2:4])), 1e-6)
    p = x[:, e.agent, :, :2]
    r = ((p - cur[:2]) * h).sum(-1) - e.profile(T, scene.dt)[1].numpy()
    g = (2.0 * (r if e.hold else np.maximum(r, 0.0)) / T)[..., None] * h
    if e.lane is not None and e.keep_in_lane > 0:
        lat, n = lateral(p, e.lane)
        g = g + e.keep_in_lane * (2.0 * lat / T)[..., None] * n
    return _own_row(e.agent, x, rows, g)


def headings(pos: np.ndarray, first: np.ndarray, min_step: float = 0.05) -> np.ndarray:
    """base.headings_from_positions in numpy: unit headings [..., T, 2] along positions [..., T+1, 2]."""
    d = np.diff(pos, axis=-2)
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    unit = d / np.maximum(n, 1e-9)
    last = np.maximum.accumulate(np.where(n[..., 0] > min_step, np.arange(d.shape[-2]), -1), axis=-1)
    seeded = np.concatenate([np.broadcast_to(first[..., None, :], unit[..., :1, :].shape), unit], -2)
    return np.take_along_axis(seeded, (last + 1)[..., None], axis=-2)


def row_headings(x: np.ndarray, current: np.ndarray, rows: list[int]) -> np.ndarray:
    """headings [B, R, T, 2] of the selected rows of x [B, A, T, >=2] along their waypoints from their current
    poses (current [A, 4]: x, y, cos, sin), as the samplers write them back."""
    cur = current[rows]
    B, R = x.shape[0], len(rows)
    pos = np.concatenate([np.broadcast_to(cur[None, :, None, :2], (B, R, 1, 2)), x[:, rows, :, :2]], 2)
    return headings(pos, np.broadcast_to(cur[None, :, 2:4], (B, R, 2)))


def collision_grad(e: CollisionAvoidance, x: np.ndarray, scene: GuidanceScene, rows: list[int],
                   circles: int = 3) -> np.ndarray | None:
    """E = sum_j mean_k relu(margin - clearance_jk)^2 with clearance the nearest circle pair's distance less the
    radii; the agent's circles translate with its waypoints (headings held), so dE/dp_k is the sum over j of
    -2 relu(.) / T times the unit vector from j's circle to the agent's of the nearest pair."""
    if e.heading_grad or not e.lateral or not set(rows) <= {0, e.agent}:
        return None  # a heading gradient, the along-path form, or a bystander that is itself guided: autograd
    arr = scene.arrays()
    others = [j for j in np.flatnonzero(arr["agent_mask"]) if j not in (0, e.agent)]
    L, W, off = arr["length"], arr["width"], arr["center_offset"]
    if others:  # as collision.within_reach: bodies whose reference points stay margin + both reaches apart
        reach = body_reach(L, W, off, circles)
        gap = np.linalg.norm(x[:, others, :, :2] - x[:, e.agent:e.agent + 1, :, :2], axis=-1).min(axis=(0, 2))
        others = [j for j, g in zip(others, gap) if g < e.margin + reach[e.agent] + reach[j]]
    if not others:
        return _own_row(e.agent, x, rows, None)
    sel = [e.agent] + others
    B, T = x.shape[0], x.shape[2]
    h = row_headings(x, arr["current"], sel)
    L, W, off = L[sel], W[sel], off[sel]
    k = np.arange(circles) - (circles - 1) / 2.0
    c = (x[:, sel, :, None, :2] + (off[None, :, None, None, None] + (L[:, None] / circles * k)[None, :, None, :, None])
         * h[:, :, :, None, :])  # [B, R, T, n, 2]
    radius = np.sqrt(W ** 2 + (L / circles) ** 2) / 2.0 - 0.2
    d = c[:, :1, :, :, None, :] - c[:, 1:, :, None, :, :]  # [B, N, T, n, n, 2]: agent's circle minus theirs
    dist = np.sqrt((d ** 2).sum(-1) + 1e-6).reshape(B, len(others), T, -1)
    best = dist.argmin(-1)
    dmin = np.take_along_axis(dist, best[..., None], -1)[..., 0]
    hinge = np.maximum(e.margin - (dmin - radius[0] - radius[1:][None, :, None]), 0.0)
    vec = np.take_along_axis(d.reshape(B, len(others), T, -1, 2), best[..., None, None], -2)[..., 0, :]
    g = (-2.0 * hinge / T / dmin)[..., None] * vec
    return _own_row(e.agent, x, rows, g.sum(1))


GRADIENTS = {LaneChange: lane_change_grad, Braking: braking_grad, CollisionAvoidance: collision_grad}
