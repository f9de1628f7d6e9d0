"""Recorded history -> model samples, through the closed loop's own observation builder.

A sample is one vehicle (the ego) at one time: its observation (2 s of history, lanes, route) and the
joint future of itself and its nearest neighbours, in the ego frame, as [x, y, cos, sin].
"""
from __future__ import annotations

import numpy as np

from sumo_bridge.frames import into_frame
from sumo_bridge.history import AgentHistory
from sumo_bridge.observation import Observation, ObservationBuilder, observed_route
from sumo_bridge.vehicle import VehicleParams, center_to_rear_axle

OBS_KEYS = ("neighbor_agents_past", "neighbor_mask", "lanes", "lanes_speed_limit", "lanes_has_speed_limit",
            "lane_mask", "route_lanes", "route_mask", "static_objects", "static_mask", "ego_state")


def to_frame(x, y, heading, origin: np.ndarray) -> np.ndarray:
    """World poses -> [..., 4] (x, y, cos, sin) in the frame of origin (x, y, heading)."""
    fx, fy = into_frame(x, y, origin[0], origin[1], np.cos(origin[2]), np.sin(origin[2]))
    rel = heading - origin[2]
    return np.stack([fx, fy, np.cos(rel), np.sin(rel)], axis=-1)


def joint_state(history: AgentHistory, obs: Observation, ego_id: str, step: int, future: int, n_pred: int,
                params: VehicleParams) -> dict[str, np.ndarray]:
    """Current state [1+n, 4], future [1+n, future, 4] and masks of ego + the n nearest neighbours.

    The ego is described by its rear axle (the frame's origin), neighbours by their box centres, as
    the bridge's reference points prescribe.
    """
    d = history.data
    ids = [ego_id] + obs.neighbor_ids[:n_pred]
    cols = np.array([history.column[i] for i in ids])
    rows = np.arange(step, step + future + 1)
    rows_ok = rows < history.num_steps
    x = np.full((future + 1, len(cols)), np.nan)
    y, h = x.copy(), x.copy()
    x[rows_ok], y[rows_ok], h[rows_ok] = (d[k][rows[rows_ok]][:, cols] for k in ("x", "y", "heading"))
    x[:, 0], y[:, 0] = center_to_rear_axle(x[:, 0], y[:, 0], h[:, 0], params)
    traj = to_frame(x, y, h, obs.origin).transpose(1, 0, 2)  # [agents, future+1, 4]
    k = 1 + n_pred
    out_traj = np.zeros((k, future + 1, 4))
    mask = np.zeros((k, future + 1), bool)
    ok = np.isfinite(traj).all(-1)
    out_traj[: len(ids)] = np.where(ok[..., None], traj, 0.0)
    mask[: len(ids)] = ok
    return {"current": out_traj[:, 0].astype(np.float32), "future": out_traj[:, 1:].astype(np.float32),
            "future_mask": mask[:, 1:], "agent_mask": mask[:, 0]}


def slice_recording(history: AgentHistory, routes: dict[str, np.ndarray], builder: ObservationBuilder,
                    past: int, future: int, stride: int, egos_per_time: int, n_pred: int,
                    rng: np.random.Generator, params: VehicleParams = VehicleParams()) -> dict[str, np.ndarray]:
    """Stacked samples of a whole recording (keys: OBS_KEYS + current, future, future_mask, agent_mask)."""
    samples: dict[str, list] = {}
    d = history.data
    for step in range(past - 1, history.num_steps - future, stride):
        now = np.isfinite(d["x"][step, : len(history.ids)])
        later = np.isfinite(d["x"][step + future, : len(history.ids)])
        moving = d["speed"][step, : len(history.ids)] > 0.5
        cand = np.flatnonzero(now & later & moving)
        if not len(cand):
            continue
        for col in rng.choice(cand, size=min(egos_per_time, len(cand)), replace=False):
            ego_id = history.ids[col]
            ahead = np.arange(step, step + future + 1, 10)
            route = observed_route(builder.config, builder.lanemap,
                                   np.stack([d["x"][ahead, col], d["y"][ahead, col]], -1), d["heading"][ahead, col],
                                   routes.get(ego_id, np.empty(0, int)))
            obs = builder.build(history, ego_id, route, step=step)
            joint = joint_state(history, obs, ego_id, step, future, n_pred, params)
            if not joint["future_mask"][0].all():
                continue
            for k in OBS_KEYS:
                samples.setdefault(k, []).append(np.asarray(getattr(obs, k), bool if "mask" in k else np.float32))
            for k, v in joint.items():
                samples.setdefault(k, []).append(v)
    return {k: np.stack(v) for k, v in samples.items()}
