"""Checkpoints as plain tensors + JSON strings, so they load with torch.load(weights_only=True)."""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import fields
from pathlib import Path

import numpy as np
import torch

from networks.errors import UserError
from networks.files import bad_file, expect, one_line

from .encoder import ModelConfig
from .model import DiffusionModel

FORMAT = "sumo-bridge-diffusion/1"
HINT = "train it again or use another checkpoint"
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
    """-> (model in eval mode, stats, observation config dict, meta dict, raw blob).

    Anything wrong with the file (empty, random bytes, a key missing, a config this code does not know,
    tensors of other shapes) is one UserError line naming it.
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(f"checkpoint {path} does not exist")
    blob = _read_blob(path)
    cfg = _model_config(blob, path)
    obs_config, meta = _json_dict(blob, "observation_config", path), _json_dict(blob, "meta", path)
    if expect_decoder is not None and cfg.decoder != expect_decoder:
        raise UserError(f"checkpoint {path} holds a {cfg.decoder} model, not {expect_decoder}")
    weights = blob.get("ema") if use_ema and "ema" in blob else blob.get("weights")
    expect(isinstance(weights, dict) and isinstance(blob.get("stats"), dict), path, "checkpoint",
           "lacks its weights or normalisation stats", HINT)
    try:
        model = DiffusionModel(cfg)
        model.load_state_dict(weights)
    except (RuntimeError, ValueError, TypeError, AssertionError) as err:
        raise UserError(f"checkpoint {path} does not fit its architecture ({one_line(err)})") from None
    model.eval()
    # fixed weights: the fast path may run this model as a cached exported graph (runtime.py)
    model.checkpoint_digest = hashlib.sha256(path.read_bytes() + (b"ema" if weights is blob.get("ema") else b"")
                                             ).hexdigest()
    return model, blob["stats"], obs_config, meta, blob


_CHECKED: dict[tuple[str, int, int, str | None], str] = {}


def check(path: str | Path, expect_decoder: str | None = None) -> None:
    """Load the checkpoint as a run would (load), keeping nothing: a bad file is its UserError now, before a
    batch hands it to any worker. Once per file version and decoder in a process."""
    p = Path(path)
    try:
        st = p.stat()
    except OSError:
        raise UserError(f"checkpoint {p} does not exist") from None
    key = (str(p.resolve()), st.st_size, st.st_mtime_ns, expect_decoder)
    if key not in _CHECKED:
        load(p, expect_decoder)
        _CHECKED[key] = "ok"


def _read_blob(path: Path) -> dict:
    """The checkpoint's dict; every torch.load failure (an empty file raises with no message) is one line."""
    expect(path.stat().st_size > 0, path, "checkpoint", "is empty", HINT)
    try:
        # numpy scalars: learning rates that checkpoints of the first training runs kept in the optimiser state
        with torch.serialization.safe_globals(_NUMPY_SCALARS):
            blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - torch raises many types (RuntimeError, UnpicklingError, EOFError)
        raise UserError(f"checkpoint {path} is corrupted or not a torch file ({one_line(err)})") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise UserError(f"{path} is not a sumo-bridge diffusion checkpoint")
    return blob


def _json_dict(blob: dict, key: str, path: Path) -> dict:
    """A JSON-object string entry of the checkpoint."""
    expect(isinstance(blob.get(key), str), path, "checkpoint", f"lacks {key}", HINT)
    try:
        value = json.loads(blob[key])
    except ValueError as err:
        raise bad_file(path, "checkpoint", f"has a {key} that is not JSON ({one_line(err)})", HINT) from None
    expect(isinstance(value, dict), path, "checkpoint", f"has a {key} that is not a JSON object", HINT)
    return value


def _model_config(blob: dict, path: Path) -> ModelConfig:
    """The architecture; keys this version does not know are named (a newer or foreign checkpoint)."""
    raw = _json_dict(blob, "model_config", path)
    unknown = sorted(set(raw) - {f.name for f in fields(ModelConfig)})
    expect(not unknown, path, "checkpoint", f"has model_config keys this version does not know: {', '.join(unknown)}",
           HINT)
    return ModelConfig(**raw)
