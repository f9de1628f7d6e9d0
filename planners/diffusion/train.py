"""Training: AdamW with warm-up, EMA, gradient clipping, perturbation augmentation, resumable checkpoints."""
from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from networks.errors import UserError
from networks.files import expect, reading, write_text_atomic
from planners.data.shards import load_shards, read_manifest

from . import checkpoint, sde
from .augment import perturb
from .batch import model_batch, to_tensors
from .encoder import ModelConfig
from .evaluate import validate, x0_loss
from .model import DiffusionModel
from .normalise import compute_stats, traj_to_model

CHECKPOINT = "checkpoint.pt"
EMA_VERSION = 2  # 2: the EMA decay warms up, so early averages are not dominated by the initial weights


@dataclass
class TrainConfig:
    decoder: str = "dit"
    steps: int = 20000
    batch: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-4
    warmup: int = 500
    ema: float = 0.999
    clip: float = 5.0
    augment_p: float = 0.5
    seed: int = 0
    eval_every: int = 1000
    val_fraction: float = 0.1
    threads: int = 2
    dim: int = 96
    decoder_depth: int = 3
    init: str = ""  # a checkpoint (training or shipped) to start from: fine-tuning, e.g. after a data change
    device: str = "cpu"  # where the optimiser steps run ("cuda", "cuda:1" on a GPU machine); data and validation stay on the CPU


def split_shards(manifest: dict, fraction: float) -> tuple[list[str], list[str]]:
    """Held out by simulation (whole shards), so validation scenes are never seen in training."""
    names = [s["file"] for s in manifest["shards"] if s["samples"]]
    if len(names) < 2:
        raise UserError("the data directory needs at least 2 non-empty shards (train + validation)")
    n_val = max(1, int(round(fraction * len(names))))
    return names[:-n_val], names[-n_val:]


def _lr(step: int, cfg: TrainConfig) -> float:
    """Plain Python floats: a numpy scalar in the optimiser state would not load with weights_only=True."""
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    frac = (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup)
    return float(cfg.lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * min(frac, 1.0)))))


def _initial_weights(cfg: TrainConfig, mcfg: ModelConfig) -> tuple[DiffusionModel, dict, dict]:
    """Weights and normalisation of cfg.init (its EMA where it has one); the architecture must match."""
    model, stats, _, meta, _ = checkpoint.load(cfg.init, expect_decoder=cfg.decoder, use_ema=True)
    if model.config_dict() != DiffusionModel(mcfg).config_dict():
        raise UserError(f"--init {cfg.init}: its model configuration differs from this run's (dim, depth, sizes)")
    prior = {"path": str(cfg.init), "steps": meta.get("step", 0), "wall_s": meta.get("wall_s", 0.0),
             "recipe_key": meta.get("data", {}).get("recipe_key", ""), "init": meta.get("init")}  # its own lineage
    return model, stats, prior


RESUME_HINT = "remove it to train from scratch, or pass a shipped checkpoint with --init"


def _check_resumable(path: Path, blob: dict, model: DiffusionModel, meta: dict) -> None:
    """A training checkpoint has what resuming reads; a shipped (exported) or damaged one is a UserError
    naming it, not a KeyError halfway into training."""
    expect(isinstance(blob.get("optimizer"), dict) and isinstance(blob.get("ema"), dict), path, "checkpoint",
           "is not a training checkpoint (no optimizer or ema state)", RESUME_HINT)
    expect(isinstance(meta.get("step"), int) and isinstance(meta.get("train"), dict), path, "checkpoint",
           "has no training step or configuration in its meta", RESUME_HINT)
    expect(set(blob["ema"]) == set(model.state_dict()), path, "checkpoint", "has EMA weights of another model",
           RESUME_HINT)


def training_device(name: str) -> torch.device:
    """The torch device of --device, or a UserError where it cannot run here (checked before any data is read)."""
    try:
        device = torch.device(name)
    except RuntimeError:
        raise UserError(f"--device {name!r}: not a torch device (cpu, cuda, cuda:N)") from None
    if device.type not in ("cpu", "cuda"):
        raise UserError(f"--device {name!r}: choose cpu or cuda[:N]")
    if device.type == "cpu" and device.index is not None:  # torch takes cpu:N and ignores the N
        raise UserError(f"--device {name!r}: the CPU takes no device index; choose cpu, cuda or cuda:N")
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise UserError(f"--device {name}: this torch ({torch.__version__}) sees no CUDA device; train with "
                            "--device cpu")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise UserError(f"--device {name}: only {torch.cuda.device_count()} CUDA device(s) here")
    return device


def _on(device: torch.device, batch: dict) -> dict:
    return {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}


def train(data_dir: str | Path, out: str | Path, cfg: TrainConfig, progress: bool = True) -> dict:
    device = training_device(cfg.device)
    torch.set_num_threads(cfg.threads)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    manifest = read_manifest(data_dir)
    train_names, val_names = split_shards(manifest, cfg.val_fraction)
    arrays = load_shards(data_dir, train_names)
    val = load_shards(data_dir, val_names)
    obs_config = manifest["recipe"]["observation"]
    n_pred = manifest["recipe"]["predicted_neighbors"]
    mcfg = ModelConfig(dim=cfg.dim, decoder=cfg.decoder, decoder_depth=cfg.decoder_depth, agents=1 + n_pred,
                       future=manifest["recipe"]["future_frames"], past_frames=manifest["recipe"]["past_frames"],
                       lane_points=obs_config["lane_points"])
    ckpt_path = out / CHECKPOINT
    meta = {"train": asdict(cfg), "data": {"dir": str(data_dir), "recipe_key": manifest["recipe_key"],
                                           "recipe": manifest["recipe"], "train_samples": len(arrays["future"]),
                                           "val_samples": len(val["future"])},
            "step": 0, "wall_s": 0.0, "history": [], "ema_version": EMA_VERSION}
    if ckpt_path.is_file():  # resume
        model, stats, _, meta, blob = checkpoint.load(ckpt_path, expect_decoder=cfg.decoder, use_ema=False)
        _check_resumable(ckpt_path, blob, model, meta)  # before the optimiser: its first build takes seconds
        model.to(device).train()
        opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        with reading(ckpt_path, "checkpoint", RESUME_HINT):
            opt.load_state_dict(blob["optimizer"])  # its state follows the parameters onto the device
        ema = {k: v.to(device) for k, v in blob["ema"].items()}
        if meta.get("ema_version") != EMA_VERSION:  # an average from before the warm-up fix: start it afresh
            ema = {k: v.detach().clone() for k, v in model.state_dict().items()}
        meta["train"]["steps"] = cfg.steps
        meta["train"]["device"] = cfg.device
    elif cfg.init:
        model, stats, meta["init"] = _initial_weights(cfg, mcfg)
        model.to(device).train()
        opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        ema = {k: v.detach().clone() for k, v in model.state_dict().items()}
    else:
        model = DiffusionModel(mcfg).to(device)
        opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        ema = {k: v.detach().clone() for k, v in model.state_dict().items()}
        stats = compute_stats(to_tensors(arrays, np.arange(min(len(arrays["future"]), 5000))))
    rng = np.random.default_rng(cfg.seed + meta["step"])
    gen = torch.Generator().manual_seed(cfg.seed + meta["step"])
    n = len(arrays["future"])
    start, tic = meta["step"], time.perf_counter()
    bar = tqdm(total=cfg.steps, initial=start, desc=f"train {cfg.decoder}", unit="step", disable=not progress)
    model.train()
    step, done = start, start
    try:
        for step in range(start, cfg.steps):
            raw = to_tensors(arrays, rng.integers(0, n, cfg.batch))
            raw = perturb(raw, cfg.augment_p, generator=gen)
            b = _on(device, model_batch(raw, stats, mcfg.agents))
            x0 = traj_to_model(raw["future"])
            t = sde.T_MIN + (1 - sde.T_MIN) * torch.rand(cfg.batch, generator=gen)
            eps = torch.randn(x0.shape, generator=gen)  # drawn on the CPU: the same numbers on any device
            loss = x0_loss(model, b, x0.to(device), t.to(device), eps.to(device))
            for g in opt.param_groups:
                g["lr"] = _lr(step, cfg)
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.clip)
            opt.step()
            decay = min(cfg.ema, (1.0 + step) / (10.0 + step))
            with torch.no_grad():
                for k, v in model.state_dict().items():
                    if v.dtype.is_floating_point:
                        ema[k].mul_(decay).add_(v.detach(), alpha=1 - decay)
                    else:
                        ema[k].copy_(v)
            bar.update(1)
            bar.set_postfix(loss=f"{loss.item():.4f}")
            done = step + 1
            if done % cfg.eval_every == 0 or done == cfg.steps:
                meta["step"] = done
                meta["wall_s"] += time.perf_counter() - tic
                tic = time.perf_counter()
                ema_model = DiffusionModel(mcfg)
                ema_model.load_state_dict(ema)  # copied onto the CPU, where validation runs
                ema_model.eval()
                metrics = validate(ema_model, val, stats)
                metrics.update(step=done, train_loss=float(loss.item()), wall_s=meta["wall_s"])
                meta["history"].append(metrics)
                meta["validation"] = metrics
                meta["ema_version"] = EMA_VERSION
                checkpoint.save(ckpt_path, model, stats, obs_config, meta, ema=ema, optimizer=opt.state_dict())
                write_text_atomic(out / "history.json", json.dumps(meta["history"], indent=2))
                bar.write(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in metrics.items()}))
    except KeyboardInterrupt:  # Ctrl-C: keep the steps made since the last checkpoint, then stop
        if done > meta["step"]:
            meta["step"] = done
            meta["wall_s"] += time.perf_counter() - tic
            checkpoint.save(ckpt_path, model, stats, obs_config, meta, ema=ema, optimizer=opt.state_dict())
        raise
    bar.close()
    return meta
