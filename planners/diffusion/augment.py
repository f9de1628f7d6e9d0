"""State-perturbation augmentation (Diffusion Planner's): displace the ego, re-join its future within 2 s.

The scene is re-expressed in the frame of a perturbed ego pose (a rigid transform of every ego-frame
point and direction), the ego is declared to stand at the new origin, and its recorded future is
blended from there onto the original by a quintic over the first 2 s.
"""
from __future__ import annotations

import torch

from sumo_bridge.frames import rotate_into

POINT_SLICES = {"neighbor_agents_past": [(0, 2)], "lanes": [(0, 2)], "route_lanes": [(0, 2)],
                "static_objects": [(0, 2)], "current": [(0, 2)], "future": [(0, 2)]}
VECTOR_SLICES = {"neighbor_agents_past": [(2, 4), (4, 6)], "lanes": [(2, 4), (4, 6), (6, 8)],
                 "route_lanes": [(2, 4), (4, 6), (6, 8)], "static_objects": [(2, 4)], "current": [(2, 4)],
                 "future": [(2, 4)]}
MASKS = {"neighbor_agents_past": "neighbor_mask", "lanes": "lane_mask", "route_lanes": "route_mask",
         "static_objects": "static_mask", "current": "agent_mask", "future": "future_mask"}


def _rotate(v: torch.Tensor, c: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """Vectors [..., 2] into the perturbed frame (cosine c, sine s of the yaw perturbation)."""
    return torch.stack(rotate_into(v[..., 0], v[..., 1], c, s), dim=-1)


def perturb(b: dict[str, torch.Tensor], p: float = 0.5, max_dy: float = 0.75, max_dyaw: float = 0.35,
            rejoin_steps: int = 20, generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
    B = b["future"].shape[0]
    on = torch.rand(B, generator=generator) < p
    dy = (torch.rand(B, generator=generator) * 2 - 1) * max_dy * on
    dyaw = (torch.rand(B, generator=generator) * 2 - 1) * max_dyaw * on
    c, s = torch.cos(dyaw), torch.sin(dyaw)
    out = dict(b)
    original_future = b["future"].clone()
    for key in POINT_SLICES:
        x = b[key].clone()
        shape = (B,) + (1,) * (x.dim() - 2)
        cb, sb = c.view(shape), s.view(shape)
        for lo, hi in POINT_SLICES[key]:
            pts = x[..., lo:hi].clone()
            pts[..., 1] = pts[..., 1] - dy.view(shape)
            x[..., lo:hi] = _rotate(pts, cb, sb)
        for lo, hi in VECTOR_SLICES[key]:
            x[..., lo:hi] = _rotate(x[..., lo:hi], cb, sb)
        m = b[MASKS[key]].bool()
        m = m.view(m.shape + (1,) * (x.dim() - m.dim()))
        out[key] = torch.where(m, x, b[key])
    # the ego stands at the origin, heading along x; its future blends onto the transformed original
    fut, cur = out["future"].clone(), out["current"].clone()
    start = cur[:, 0]  # where the recorded ego now is, in the perturbed frame
    w = torch.clamp(torch.arange(1, fut.shape[2] + 1, dtype=fut.dtype) / rejoin_steps, max=1.0)
    w = 10 * w ** 3 - 15 * w ** 4 + 6 * w ** 5
    origin = torch.tensor([0.0, 0.0, 1.0, 0.0], dtype=fut.dtype)
    offset = (origin - start)[:, None, :] * (1 - w)[None, :, None]
    ego = fut[:, 0] + offset
    ego[..., 2:4] = ego[..., 2:4] / ego[..., 2:4].norm(dim=-1, keepdim=True).clamp(min=1e-6)
    fut[:, 0] = torch.where(on[:, None, None], ego, original_future[:, 0])
    cur[:, 0] = torch.where(on[:, None], origin.expand(B, 4), b["current"][:, 0])
    out["future"], out["current"] = fut, cur
    return out
