"""Normalisation: trajectories by fixed affine maps (Diffusion Planner's), other features z-scored per key.

The statistics are computed once from training data and saved in every checkpoint, so a model
always sees its inputs scaled as it was trained.
"""
from __future__ import annotations

import torch

FEATURE_KEYS = {"neighbor_agents_past": "neighbor_mask", "lanes": "lane_mask", "route_lanes": "route_mask",
                "static_objects": "static_mask"}
TRAJ_SHIFT = torch.tensor([10.0, 0.0, 0.0, 0.0])
TRAJ_SCALE = torch.tensor([20.0, 20.0, 1.0, 1.0])


def traj_to_model(x: torch.Tensor) -> torch.Tensor:
    return (x - TRAJ_SHIFT.to(x)) / TRAJ_SCALE.to(x)


def traj_from_model(x: torch.Tensor) -> torch.Tensor:
    return x * TRAJ_SCALE.to(x) + TRAJ_SHIFT.to(x)


def _valid_rows(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    m = mask.bool()
    while m.dim() < x.dim() - 1:
        m = m.unsqueeze(-1)
    return x[m.expand(x.shape[:-1])]


def compute_stats(data: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Per-channel mean and std of each feature key over its valid (unpadded) rows."""
    stats = {}
    for key, mkey in FEATURE_KEYS.items():
        rows = _valid_rows(data[key], data[mkey])
        if len(rows) == 0:
            rows = torch.zeros(1, data[key].shape[-1])
        stats[f"{key}.mean"] = rows.mean(0)
        stats[f"{key}.std"] = rows.std(0).clamp(min=1e-3) if len(rows) > 1 else torch.ones(rows.shape[-1])
    sl = data["lanes_speed_limit"][data["lane_mask"].bool()]
    stats["speed.mean"] = sl.mean(0) if len(sl) else torch.zeros(1)
    stats["speed.std"] = sl.std(0).clamp(min=1e-3) if len(sl) > 1 else torch.ones(1)
    return stats


def _unit(v: torch.Tensor) -> torch.Tensor:
    return v / v.norm(dim=-1, keepdim=True).clamp(min=1e-6)


def normalise_batch(b: dict[str, torch.Tensor], stats: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Raw ego-frame arrays -> model inputs (z-scored features, poses for positional embeddings)."""
    out = {k: v for k, v in b.items()}
    agents, lanes, statics = b["neighbor_agents_past"], b["lanes"], b["static_objects"]
    mid = lanes.shape[2] // 2
    out["agent_pose"] = traj_to_model(agents[:, :, -1, :4])
    out["lane_pose"] = torch.cat([traj_to_model(lanes[:, :, mid, :4])[..., :2], _unit(lanes[:, :, mid, 2:4])], -1)
    out["static_pose"] = traj_to_model(statics[..., :4])
    for key, mkey in FEATURE_KEYS.items():
        m = b[mkey].bool()
        z = (b[key] - stats[f"{key}.mean"].to(b[key])) / stats[f"{key}.std"].to(b[key])
        shape = m.shape + (1,) * (z.dim() - m.dim())
        out[key] = z * m.view(shape)
    out["lanes_speed_limit"] = (b["lanes_speed_limit"] - stats["speed.mean"]) / stats["speed.std"] * b["lane_mask"][..., None]
    out["lanes_has_speed_limit"] = b["lanes_has_speed_limit"].float()
    for mkey in ("neighbor_mask", "lane_mask", "route_mask", "static_mask"):
        out[mkey] = b[mkey].bool()
    for pose, mkey in (("agent_pose", "neighbor_mask"), ("lane_pose", "lane_mask"), ("static_pose", "static_mask")):
        out[pose] = out[pose] * out[mkey][..., None]
    return out
