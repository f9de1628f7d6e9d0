"""Export a training checkpoint as shipped weights (EMA only) with a model card beside it."""
from __future__ import annotations

import json
from pathlib import Path

import torch

from . import checkpoint


def export(ckpt: str | Path, out: str | Path) -> Path:
    model, stats, obs_config, meta, _ = checkpoint.load(ckpt, use_ema=True)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    checkpoint.save(out, model, stats, obs_config, meta)
    out.with_suffix(".md").write_text(card(model.config_dict(), obs_config, meta, sum(p.numel() for p in model.parameters())))
    return out


def _where(train: dict) -> str:
    """What ran the optimiser steps (checkpoints from before --device trained on the CPU)."""
    device = train.get("device", "cpu")
    cpu = f"{train['threads']} CPU thread(s)"
    return cpu if device == "cpu" else f"{device} (data on {cpu})"


def _init_lines(meta: dict) -> list[str]:
    """The weights' lineage, newest first: each checkpoint it was fine-tuned from, with its steps and data."""
    lines, init, first = [], meta.get("init"), True
    while init:
        lines.append(f"- {'initialised' if first else 'which was initialised'} from `{Path(init['path']).name}`: "
                     f"{init['steps']:,} earlier steps ({init['wall_s'] / 3600:.2f} h) on data `{init['recipe_key']}`"
                     + (", then fine-tuned for the steps above" if first else ""))
        init, first = init.get("init"), False
    return lines


def weights_version(decoder: str, meta: dict) -> str:
    """The weights' version name: the decoder and how many trainings its lineage holds (dit-v4: three
    fine-tunes on top of a first training)."""
    depth, init = 1, meta.get("init")
    while init:
        depth, init = depth + 1, init.get("init")
    return f"{decoder}-v{depth}"


def card(model_cfg: dict, obs_cfg: dict, meta: dict, params: int) -> str:
    v = meta.get("validation", {})
    data = meta["data"]
    lines = [
        f"# Model card: diffusion traffic model, {model_cfg['decoder'].upper()} decoder", "",
        "Joint ego + neighbour futures (x0 prediction of x, y, cos, sin for 8 s at 10 Hz) under a VP SDE, "
        "trained on SUMO traffic by `sumo-bridge train`.", "",
        "## Configuration", f"- version: {weights_version(model_cfg['decoder'], meta)}", f"- parameters: {params:,}", f"- model: `{json.dumps(model_cfg)}`",
        f"- observation: `{json.dumps(obs_cfg)}`", f"- training: `{json.dumps(meta['train'])}`", "",
        "## Data recipe", f"- data directory key: `{data['recipe_key']}` (`sumo-bridge collect`)",
        f"- train samples: {data['train_samples']:,}, validation samples (held-out simulations): "
        f"{data['val_samples']:,}", f"- recipe: `{json.dumps(data['recipe'])}`", "",
        "## Training", f"- steps: {meta['step']:,} at batch {meta['train']['batch']} "
        f"({meta['step'] * meta['train']['batch']:,} sample-views)", f"- wall time: {meta['wall_s'] / 3600:.2f} h on "
        f"{_where(meta['train'])}", *_init_lines(meta), "",
        "## Validation (EMA weights, 10 DPM-Solver++ steps, temperature 0.5)",
        f"- x0 loss: {v.get('val_loss', float('nan')):.4f}",
        f"- ego ADE: {v.get('ade_model', float('nan')):.2f} m (constant velocity {v.get('ade_cv', float('nan')):.2f} m, "
        f"ratio {v.get('ade_vs_cv', float('nan')):.2f})",
        f"- ego FDE at 8 s: {v.get('fde_model', float('nan')):.2f} m (constant velocity "
        f"{v.get('fde_cv', float('nan')):.2f} m, ratio {v.get('fde_vs_cv', float('nan')):.2f})", "",
        "Load with `planners.diffusion.checkpoint.load` (torch.load with weights_only=True).",
    ]
    return "\n".join(lines) + "\n"
