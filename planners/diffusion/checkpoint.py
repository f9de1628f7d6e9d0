"""Checkpoints as plain tensors + JSON strings, so they load with torch.load(weights_only=True)."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import torch

from networks.errors import UserError

from .encoder import ModelConfig
from .model import DiffusionModel

FORMAT = "sumo-bridge-diffusion/1"
_NUMPY_CORE = np._core if hasattr(np, "_core") else np.core
_NUMPY_SCALARS = [_NUMPY_CORE.multiarray.scalar, np.dtype, type(np.dtype(np.float64))]


def save(path: str | Path, model: DiffusionModel, stats: dict[str, torch.Tensor], obs_config: dict,
         meta: dict, ema: dict | None = None, optimizer: dict | None = None) -> None:
    """Write atomically: a checkpoint is never half-written when training is killed."""
    blob = {"format": FORMAT, "model_config": json.dumps(model.config_dict()),
            "observation_config": json.dumps(obs_config), "meta": json.dumps(meta),
            "weights": model.state_dict(), "stats": stats}
    if ema is not None:
        blob["ema"] = ema
    if optimizer is not None:
        blob["optimizer"] = optimizer
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(blob, tmp)
    os.replace(tmp, path)


def load(path: str | Path, expect_decoder: str | None = None, use_ema: bool = True):
    """-> (model in eval mode, stats, observation config dict, meta dict, raw blob)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"checkpoint {path} does not exist")
    try:
        # numpy scalars: learning rates that checkpoints of the first training runs kept in the optimiser state
        with torch.serialization.safe_globals(_NUMPY_SCALARS):
            blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        raise UserError(f"checkpoint {path} is corrupted or not a torch file: {str(err).splitlines()[0]}")
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise UserError(f"{path} is not a sumo-bridge diffusion checkpoint")
    cfg = ModelConfig(**json.loads(blob["model_config"]))
    if expect_decoder is not None and cfg.decoder != expect_decoder:
        raise UserError(f"checkpoint {path} holds a {cfg.decoder} model, not {expect_decoder}")
    model = DiffusionModel(cfg)
    weights = blob.get("ema") if use_ema and "ema" in blob else blob["weights"]
    try:
        model.load_state_dict(weights)
    except RuntimeError as err:
        raise UserError(f"checkpoint {path} does not fit its architecture: {str(err).splitlines()[0]}")
    model.eval()
    return model, blob["stats"], json.loads(blob["observation_config"]), json.loads(blob["meta"]), blob
