"""Validation: x0 loss at fixed noise levels, ego ADE/FDE of sampled plans against constant velocity."""
from __future__ import annotations

import numpy as np
import torch

from . import sde
from .batch import model_batch, to_tensors
from .fast import encode, plan_denoiser
from .model import DiffusionModel
from .normalise import traj_from_model, traj_to_model
from .solver import sample, time_steps

STEP_S = 0.1


def x0_loss(model: DiffusionModel, b: dict, x0: torch.Tensor, t: torch.Tensor, eps: torch.Tensor | None = None):
    """Ego MSE plus the mean over valid neighbour points (Diffusion Planner's loss), on normalised coordinates."""
    x_t = sde.noise(x0, t, eps)
    pred = model(b, x_t, t)
    err = ((pred - x0) ** 2).mean(-1)  # [B, A, F]
    mask = b["future_mask"].float()
    ego = (err[:, 0] * mask[:, 0]).sum() / mask[:, 0].sum().clamp(min=1)
    nb = (err[:, 1:] * mask[:, 1:]).sum() / mask[:, 1:].sum().clamp(min=1)
    return ego + nb


def plan_samples(model: DiffusionModel, b: dict, steps: int = 10, temperature: float = 0.5,
                 generator: torch.Generator | None = None, noise: torch.Tensor | None = None,
                 exact: bool = False) -> torch.Tensor:
    """[B, A, F, 4] sampled joint futures in metres (ego frame); `noise` fixes the initial sample.

    Unguided, so it runs without autograd (inference mode; the result is an ordinary tensor). Encoder and
    denoiser are fast.py's (ONNX Runtime where it runs, else the model's numbers bit for bit); `exact` = the
    model's nn.Module forward, the reference.
    """
    with torch.inference_mode():
        ctx = model.encode(b) if exact else encode(model, b)
        B = b["current_n"].shape[0]
        cfg = model.cfg
        if noise is None:
            noise = torch.randn(B, cfg.agents, cfg.future, 4, generator=generator)
        x_T = temperature * noise
        denoise = plan_denoiser(model, ctx, b["current_n"], b["agent_mask"], exact)
        x = traj_from_model(sample(denoise, x_T, time_steps(steps)))
    return x.clone()


@torch.no_grad()
def validate(model: DiffusionModel, arrays: dict[str, np.ndarray], stats, n_loss: int = 1024, n_plan: int = 256,
             seed: int = 0) -> dict[str, float]:
    g = torch.Generator().manual_seed(seed)
    n = len(arrays["future"])
    idx = np.random.default_rng(seed).permutation(n)
    losses = []
    for chunk in np.array_split(idx[: min(n_loss, n)], max(1, min(n_loss, n) // 128)):
        raw = to_tensors(arrays, chunk)
        b = model_batch(raw, stats, model.cfg.agents)
        x0 = traj_to_model(raw["future"])
        t = sde.T_MIN + (1 - sde.T_MIN) * torch.rand(len(chunk), generator=g)
        losses.append(float(x0_loss(model, b, x0, t, torch.randn(x0.shape, generator=g))) * len(chunk))
    out = {"val_loss": sum(losses) / min(n_loss, n)}
    sel = idx[: min(n_plan, n)]
    raw = to_tensors(arrays, sel)
    b = model_batch(raw, stats, model.cfg.agents)
    pred = plan_samples(model, b, generator=g)[:, 0, :, :2].numpy()
    truth = raw["future"][:, 0, :, :2].numpy()
    v = raw["ego_state"][:, 0].numpy()
    t = STEP_S * np.arange(1, truth.shape[1] + 1)
    cv = np.stack([v[:, None] * t[None], np.zeros_like(v[:, None] * t[None])], -1)
    for name, p in (("model", pred), ("cv", cv)):
        d = np.linalg.norm(p - truth, axis=-1)
        out[f"ade_{name}"], out[f"fde_{name}"] = float(d.mean()), float(d[:, -1].mean())
    out["ade_vs_cv"] = out["ade_model"] / out["ade_cv"]
    out["fde_vs_cv"] = out["fde_model"] / out["fde_cv"]
    return out
