"""Diffusion planner quality and speed: held-out ADE/FDE against constant velocity, plan latency.

Run: python benchmarks/bench_diffusion.py --data DIR [--samples 1024] [--threads 2]
Uses the shipped weights (planners/weights/{dit,ssds}.pt) and the held-out shards of DIR (the last 10 %,
as in training). Prints figures measured in this one run.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from planners.data.shards import load_shards, read_manifest
from planners.diffusion import checkpoint
from planners.diffusion.batch import model_batch, to_tensors
from planners.diffusion.evaluate import plan_samples, validate
from planners.diffusion.planner import shipped_weights
from planners.diffusion.train import split_shards


def latency(model, stats, arrays, n: int = 30) -> float:
    """ms per plan of one scene: encoder once + 10 solver steps + final denoise."""
    raw = to_tensors(arrays, np.arange(1))
    b = model_batch(raw, stats, model.cfg.agents)
    plan_samples(model, b)
    tic = time.perf_counter()
    for _ in range(n):
        plan_samples(model, b)
    return 1e3 * (time.perf_counter() - tic) / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--samples", type=int, default=1024)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    _, val_names = split_shards(read_manifest(args.data), 0.1)
    val = load_shards(args.data, val_names)
    print(f"held-out samples: {len(val['future'])} (evaluating {min(args.samples, len(val['future']))})")
    for decoder in ("dit", "ssds"):
        model, stats, _, meta, _ = checkpoint.load(shipped_weights(decoder))
        m = validate(model, val, stats, n_loss=args.samples, n_plan=args.samples, seed=1)
        ms = latency(model, stats, val)
        print(f"{decoder:>4}: ADE {m['ade_model']:.2f} m vs CV {m['ade_cv']:.2f} m ({100 * (1 - m['ade_vs_cv']):+.0f} %), "
              f"FDE {m['fde_model']:.2f} m vs CV {m['fde_cv']:.2f} m ({100 * (1 - m['fde_vs_cv']):+.0f} %), "
              f"val loss {m['val_loss']:.4f}, plan {ms:.1f} ms on {args.threads} threads (10 steps)")


if __name__ == "__main__":
    main()
