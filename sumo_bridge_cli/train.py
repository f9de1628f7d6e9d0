"""`sumo-bridge train`: train the diffusion model (DiT or SSDS decoder), resumable."""
from __future__ import annotations

from networks.bounds import SEED, Bound
from networks.errors import UserError

from .args import number, writable_dir, writable_file

COUNT = Bound(1, 100_000_000, integer=True)
THREADS = Bound(1, 1024, integer=True)


def add_parser(sub) -> None:
    p = sub.add_parser("train", help="train the diffusion traffic model on collected data (resumable)",
                       description="Train the joint ego + neighbour diffusion model. Re-running with the same -o "
                                   "resumes from OUT/checkpoint.pt; --steps is the total to reach.")
    p.add_argument("--decoder", choices=["dit", "ssds"], default="dit", help="decoder architecture (default dit)")
    p.add_argument("--data", required=True, help="data directory made by `sumo-bridge collect`")
    p.add_argument("-o", "--out", required=True, help="training directory (checkpoint.pt, history.json)")
    p.add_argument("--steps", type=number(COUNT), default=20000, help="total optimiser steps (default 20000)")
    p.add_argument("--batch", type=number(Bound(1, 65_536, integer=True)), default=64, help="batch size (default 64)")
    p.add_argument("--lr", type=number(Bound(0.0, 1.0, above=True)), default=1e-3, help="peak learning rate (default 1e-3)")
    p.add_argument("--dim", type=number(Bound(8, 2048, integer=True)), default=96, help="model width (default 96)")
    p.add_argument("--eval-every", type=number(COUNT), default=1000, help="steps between validation + checkpoint")
    p.add_argument("--threads", type=number(THREADS), default=2, help="torch CPU threads (default 2)")
    p.add_argument("--device", default="cpu", help="where the optimiser steps run: cpu (default) or cuda[:N] on a "
                                                 "machine with a GPU (data and validation stay on the CPU)")
    p.add_argument("--seed", type=number(SEED), default=0)
    p.add_argument("--init", default="", help="start from this checkpoint (training or shipped .pt, same "
                                              "architecture): fine-tune after a data change")
    p.add_argument("--warmup", type=number(Bound(0, 100_000_000, integer=True)), default=500, help="learning-rate warm-up steps (default 500)")
    p.add_argument("--card", default=None, help="also export the EMA weights and a model card to this .pt path")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=execute)


def execute(args) -> int:
    from planners.diffusion.modelcard import export
    from planners.diffusion.train import CHECKPOINT, TrainConfig, train, training_device

    from planners.diffusion.encoder import ModelConfig

    heads = ModelConfig().heads
    if args.dim % heads:
        raise UserError(f"argument --dim: {args.dim} must be a multiple of {heads} (the attention heads)")
    training_device(args.device)  # a GPU asked for where there is none: said now, before the data is read
    writable_dir(args.out)
    if args.card:
        writable_file(args.card, "--card")  # checked now, not after hours of training
    cfg = TrainConfig(decoder=args.decoder, steps=args.steps, batch=args.batch, lr=args.lr, dim=args.dim,
                      eval_every=min(args.eval_every, args.steps), threads=args.threads, seed=args.seed,
                      init=args.init, warmup=args.warmup, device=args.device)
    meta = train(args.data, args.out, cfg, progress=not args.quiet)
    v = meta.get("validation", {})
    print(f"{args.decoder}: step {meta['step']}, val loss {v.get('val_loss', float('nan')):.4f}, "
          f"ADE {v.get('ade_model', float('nan')):.2f} m vs CV {v.get('ade_cv', float('nan')):.2f} m")
    if args.card:
        path = export(f"{args.out}/{CHECKPOINT}", args.card)
        print(f"exported {path} and its model card")
    return 0
