"""One entry point for guided sampling of the diffusion model: none, DPS or DAPSE, on a batch of one scene."""
from __future__ import annotations

import torch

from planners.diffusion import solver
from planners.diffusion.fast import encode, plan_denoiser
from planners.diffusion.model import DiffusionModel
from planners.diffusion.normalise import traj_from_model
from sumo_bridge.vehicle import VehicleParams

from .common import energy_on_model, recompute_headings, row_mask
from .config import GuidanceSpec
from .dapse import DAPSETrace, dapse_sample
from .dps import dps_sample
from .energies.base import GuidanceScene
from .geometry import SceneMap


def denoiser(model: DiffusionModel, b: dict, B: int = 1, exact: bool = False):
    """denoise(x_t, t) -> x0 with the scene encoded once (as in Diffusion Planner, the encoder runs once per plan).

    Encoder and denoiser are fast.py's: ONNX Runtime where it runs, else torch (the encoder without autograd on
    the unfused attention path, the numbers an encode under autograd gives; the denoiser bit for bit the
    model's); `exact`: the model's own forward. B: the sample batch size.
    """
    ctx = model.encode(b) if exact else encode(model, b, fused=False)
    return plan_denoiser(model, ctx, b["current_n"].expand(B, -1, -1), b["agent_mask"].expand(B, -1), exact)


def scene_from_raw(raw: dict, i: int = 0, scene_map: SceneMap | None = None, ego: VehicleParams = VehicleParams(),
                   dt: float = 0.1) -> GuidanceScene:
    """The energies' view of sample i of a raw (un-normalised) batch: current poses, velocities, sizes."""
    cur = raw["current"][i].double()
    A = cur.shape[0]
    n = A - 1
    past = raw["neighbor_agents_past"][i, :n, -1].double()
    vel = torch.zeros(A, 2, dtype=torch.float64)
    vel[0, 0] = float(raw["ego_state"][i, 0])
    vel[1:] = past[:, 4:6]
    length = torch.cat([torch.tensor([ego.length], dtype=torch.float64), past[:, 7]])
    width = torch.cat([torch.tensor([ego.width], dtype=torch.float64), past[:, 6]])
    mask = raw["agent_mask"][i].bool()
    length = torch.where(mask, length, torch.full_like(length, 4.5))
    width = torch.where(mask, width, torch.full_like(width, 1.8))
    off = torch.zeros(A, dtype=torch.float64)
    off[0] = ego.center_offset
    return GuidanceScene(cur.float(), vel.float(), mask, length.float(), width.float(), scene_map, dt, off.float())


def guided_sample(spec: GuidanceSpec, model: DiffusionModel, b: dict, scene: GuidanceScene, generator: torch.Generator,
                  temperature: float = 0.5, unguided_steps: int = 10, trace: DAPSETrace | None = None,
                  x_T: torch.Tensor | None = None) -> torch.Tensor:
    """[1, A, T, 4] joint sample in metres (ego frame). The energy's triggers must be updated beforehand."""
    cfg = model.cfg
    if x_T is None:
        x_T = temperature * torch.randn(1, cfg.agents, cfg.future, 4, generator=generator)
    exact = spec.sampler == "dps" and spec.dps.exact
    denoise = denoiser(model, b, x_T.shape[0], exact)
    with torch.no_grad():
        if spec.sampler == "none" or spec.energy is None:
            x = solver.sample(denoise, x_T, solver.time_steps(unguided_steps))
        elif spec.sampler == "dps":
            x = dps_sample(denoise, x_T, spec.energy, scene, spec.dps, spec.rows)
        else:
            rows = spec.rows if spec.rows is not None else spec.energy.rows
            mask = row_mask(x_T, rows)
            fn = energy_on_model(spec.energy, scene) if getattr(spec.energy, "active", True) else None
            x = dapse_sample(denoise, x_T, fn, spec.dapse, mask, generator, trace,
                             order=getattr(spec.energy, "order", 0))
            x = recompute_headings(x, scene, rows)
    return traj_from_model(x)
