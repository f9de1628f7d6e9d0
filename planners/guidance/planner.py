"""GuidedDiffusionPlanner: the diffusion ego planner with a [guidance] section (DPS or DAPSE).

A subclass, so planners/diffusion/planner.py stays untouched; with guidance=None it plans exactly like
DiffusionPlanner. Lane geometry for the energies comes from the run's LaneMap around the observation's
origin (the ego rear axle world pose), rebuilt each plan; triggers latch across plans until reset().
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from planners.diffusion.batch import model_batch
from planners.diffusion.planner import EGO_STITCH_S, DiffusionPlanner, observation_tensors
from networks.errors import UserError
from sumo_bridge.observation import Observation
from sumo_bridge.planner import PlannerContext
from sumo_bridge.trajectory import Trajectory

from .config import GuidanceSpec, load_guidance
from .energies.base import GuidanceScene
from .geometry import scene_from_lanemap, scene_from_observation
from .sampling import guided_sample, scene_from_raw


class GuidedDiffusionPlanner(DiffusionPlanner):
    def __init__(self, weights: str | Path | None = None, decoder: str = "dit", steps: int = 10,
                 temperature: float = 0.5, threads: int = 1, fixed_noise: bool = True,
                 guidance: GuidanceSpec | str | Path | None = None, stitch_s: float = EGO_STITCH_S):
        super().__init__(weights, decoder, steps, temperature, threads, fixed_noise, stitch_s)
        self.guidance = load_guidance(guidance) if isinstance(guidance, (str, Path)) else guidance
        self.lanemap = None
        self._check_rows(f"guidance file {guidance}" if isinstance(guidance, (str, Path)) else "guidance")

    def _check_rows(self, where: str) -> None:
        """Every row the guidance names must be a row of this model: found now, not as a fault every plan."""
        spec, agents = self.guidance, self.model.cfg.agents
        if spec is None:
            return
        named = set(spec.rows or ()) | set(spec.energy.rows if spec.energy is not None else ())
        beyond = sorted(r for r in named if r >= agents)
        if beyond:
            raise UserError(f"{where}: row {beyond[0]} is not a row of the model ({agents} rows: 0 is the ego, "
                            f"1..{agents - 1} the neighbours)")

    def reset(self, context: PlannerContext) -> None:
        super().reset(context)
        self.lanemap = context.lanemap
        self.vehicle = context.vehicle
        if self.guidance is not None and self.guidance.energy is not None:
            self.guidance.energy.reset()
        if self.guidance is not None and self.guidance.gate is not None:
            self.guidance.gate.reset()

    def sample(self, obs: Observation) -> np.ndarray:
        """The guided joint sample [A, T, 4] (x, y, cos, sin; ego frame, metres); rows as in obs.

        The ego planner keeps row 0; the adversary controller keeps row 1 (its vehicle listed first).
        """
        raw = observation_tensors(obs, self.model.cfg.agents)
        return self.guided_sample(raw, self.scene(raw, obs))

    def scene(self, raw: dict[str, torch.Tensor], obs: Observation) -> GuidanceScene:
        """The energies' view of this observation: poses, velocities, sizes and the lanes around the ego."""
        if self.lanemap is not None:
            smap = scene_from_lanemap(self.lanemap, np.asarray(obs.origin, float))
        else:
            smap = scene_from_observation(np.asarray(obs.lanes), np.asarray(obs.lane_mask))
        return scene_from_raw(raw, 0, smap, self.vehicle, self.dt)

    def guided_sample(self, raw: dict[str, torch.Tensor], scene: GuidanceScene) -> np.ndarray:
        agents = self.model.cfg.agents
        spec = self.guidance
        if spec is None or spec.energy is None:
            spec = GuidanceSpec()
        if spec.energy is not None:
            spec.energy.update(scene)
        with torch.no_grad():
            b = model_batch(raw, self.stats, agents)
        x_T = None if getattr(self, "noise", None) is None else self.temperature * self.noise
        x = guided_sample(spec, self.model, b, scene, self.generator, self.temperature, self.steps, x_T=x_T)[0].numpy()
        valid = raw["agent_mask"][0].numpy()
        return np.where(valid[:, None, None], x, np.nan)

    def plan(self, obs: Observation) -> Trajectory:
        spec = self.guidance
        if spec is None or spec.sampler == "none" or spec.energy is None:
            return super().plan(obs)
        raw = observation_tensors(obs, self.model.cfg.agents)
        scene = self.scene(raw, obs)
        if spec.gate is not None:  # the unguided plan first; guided only under a threat (gate.py)
            x = self.unguided_sample(raw)
            if not spec.gate.guide(torch.as_tensor(x)[None], scene, float(obs.time)):
                return self.drive(x, raw, obs)
        return self.drive(self.guided_sample(raw, scene), raw, obs)
