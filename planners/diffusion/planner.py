"""The diffusion ego planner: the ego's row of a joint (ego + neighbours) sample of the trained model.

Neighbour predictions of the same sample are exposed as `neighbor_predictions` (ego frame), which the
engine keeps in the run log. The model's own observation sizes come from its checkpoint.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from networks.files import reading
from sumo_bridge.observation import Observation, ObservationConfig
from sumo_bridge.planner import PlannerContext
from sumo_bridge.trajectory import Trajectory

from . import checkpoint
from .cards import WEIGHTS_DIR
from .batch import INPUT_KEYS, model_batch
from .evaluate import STEP_S, plan_samples
from .stitch import stitch

# the ego row's start offset fades out over this horizon (planners/diffusion/stitch.py); 0 = the raw row
EGO_STITCH_S = 2.0



def shipped_weights(decoder: str) -> Path:
    return WEIGHTS_DIR / f"{decoder}.pt"


def observation_tensors(obs: Observation, agents: int) -> dict[str, torch.Tensor]:
    """A batch of one from a live observation, in the layout of the training samples."""
    raw = {k: torch.as_tensor(np.asarray(getattr(obs, k)))[None] for k in INPUT_KEYS}
    raw = {k: v.bool() if "mask" in k else v.float() for k, v in raw.items()}
    n = agents - 1
    current = torch.zeros(1, agents, 4)
    current[0, 0, 2] = 1.0
    current[0, 1:] = raw["neighbor_agents_past"][0, :n, -1, :4]
    mask = torch.zeros(1, agents, dtype=torch.bool)
    mask[0, 0] = True
    mask[0, 1:] = raw["neighbor_mask"][0, :n]
    raw["current"], raw["agent_mask"] = current, mask
    return raw


class DiffusionPlanner:
    def __init__(self, weights: str | Path | None = None, decoder: str = "dit", steps: int = 10,
                 temperature: float = 0.5, threads: int = 1, fixed_noise: bool = True,
                 stitch_s: float = EGO_STITCH_S):
        path = Path(weights) if weights is not None else shipped_weights(decoder)
        self.model, self.stats, obs_cfg, self.meta, _ = checkpoint.load(path, expect_decoder=decoder)
        with reading(path, "checkpoint", checkpoint.HINT):  # an observation_config key this version lacks
            self.observation_config = ObservationConfig(**obs_cfg)
        self.steps, self.temperature, self.threads = steps, temperature, threads
        # the same initial noise every replan: the ODE sampler is deterministic, so plans change only as
        # the scene does, instead of jumping between modes every 0.1 s
        self.fixed_noise = fixed_noise
        self.stitch_s = stitch_s
        self.neighbor_predictions: np.ndarray | None = None

    def reset(self, context: PlannerContext) -> None:
        torch.set_num_threads(self.threads)
        self.generator = torch.Generator().manual_seed(context.seed)
        self.dt = context.dt
        cfg = self.model.cfg
        self.noise = torch.randn(1, cfg.agents, cfg.future, 4, generator=self.generator) if self.fixed_noise else None

    def plan(self, obs: Observation) -> Trajectory:
        raw = observation_tensors(obs, self.model.cfg.agents)
        return self.drive(self.unguided_sample(raw), raw, obs)

    def unguided_sample(self, raw: dict[str, torch.Tensor]) -> np.ndarray:
        """The joint sample [A, T, 4] (ego frame, metres) of a batch of one from observation_tensors."""
        with torch.no_grad():
            b = model_batch(raw, self.stats, self.model.cfg.agents)
            return plan_samples(self.model, b, self.steps, self.temperature, self.generator, self.noise)[0].numpy()

    def drive(self, x: np.ndarray, raw: dict[str, torch.Tensor], obs: Observation) -> Trajectory:
        """The joint sample x [A, T, 4] as the plan (row 0) and the neighbours' predictions (rows 1..)."""
        valid = raw["agent_mask"][0, 1:].numpy()
        self.neighbor_predictions = np.where(valid[:, None, None], x[1:, :, :2], np.nan)
        return self.ego_trajectory(x[0], obs)

    def ego_trajectory(self, ego: np.ndarray, obs: Observation) -> Trajectory:
        """The ego row [T, 4] (ego frame) as the plan, started where the ego is and goes (see stitch)."""
        if self.stitch_s > 0:
            current = np.array([0.0, 0.0, 1.0, 0.0, float(obs.ego_state[0]), 0.0])
            ego = stitch(ego, current, STEP_S, self.stitch_s)
        return row_trajectory(ego)


def row_trajectory(row: np.ndarray, start: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Trajectory:
    """One agent's sampled row [T, 4] (ego frame) as a Trajectory from its current pose `start`
    (x, y, heading in the same frame; the ego's is the origin)."""
    t = STEP_S * np.arange(0, row.shape[0] + 1)
    heading = np.unwrap(np.concatenate([[start[2]], np.arctan2(row[:, 3], row[:, 2])]))
    return Trajectory(t=t, x=np.concatenate([[start[0]], row[:, 0]]), y=np.concatenate([[start[1]], row[:, 1]]),
                      heading=heading, frame="ego")
