"""Samples (raw ego-frame arrays) -> the tensors the model consumes, for training and planning alike."""
from __future__ import annotations

import numpy as np
import torch

from .normalise import normalise_batch, traj_to_model

INPUT_KEYS = ("neighbor_agents_past", "neighbor_mask", "lanes", "lanes_speed_limit", "lanes_has_speed_limit",
              "lane_mask", "route_lanes", "route_mask", "static_objects", "static_mask", "ego_state")
VEL_SCALE = 20.0


def current_state(b: dict[str, torch.Tensor], agents: int) -> torch.Tensor:
    """[B, agents, 6]: normalised pose of ego + predicted neighbours and their ego-frame velocity."""
    pose = traj_to_model(b["current"])
    vel = torch.zeros(pose.shape[:2] + (2,), dtype=pose.dtype)
    vel[:, 0, 0] = b["ego_state"][:, 0]
    n = agents - 1
    vel[:, 1:] = b["neighbor_agents_past"][:, :n, -1, 4:6]
    return torch.cat([pose, vel / VEL_SCALE], dim=-1) * b["agent_mask"][..., None]


def model_batch(raw: dict[str, torch.Tensor], stats: dict[str, torch.Tensor], agents: int) -> dict[str, torch.Tensor]:
    b = normalise_batch(raw, stats)
    b["current_n"] = current_state(raw, agents)
    b["agent_mask"] = raw["agent_mask"].bool()
    return b


def to_tensors(arrays: dict[str, np.ndarray], idx=None) -> dict[str, torch.Tensor]:
    out = {}
    for k, v in arrays.items():
        a = v if idx is None else v[idx]
        out[k] = torch.from_numpy(np.ascontiguousarray(a)) if a.dtype == bool else torch.from_numpy(
            np.ascontiguousarray(a, dtype=np.float32))
    return out
