"""`sumo-bridge collect`: record SUMO traffic and slice it into training samples."""
from __future__ import annotations

from networks.bounds import SEED, WORKERS, Bound

from .args import number, writable_dir


def add_parser(sub) -> None:
    p = sub.add_parser("collect", help="record SUMO traffic on generated networks into sample shards",
                       description="Record SUMO traffic at 10 Hz on a family of generated networks (random lane "
                                   "counts, curvature, ramps, lane drops, urban grid; traffic models, densities, "
                                   "lane-change models) and slice it with the closed loop's observation builder.")
    p.add_argument("-o", "--out", required=True, help="data directory (shards + manifest.json)")
    p.add_argument("--sims", type=number(Bound(1, 100_000, integer=True)), default=96, help="simulations to record (default 96)")
    p.add_argument("--record", type=number(Bound(10.0, 3600.0, above=True)), default=60.0, help="seconds recorded per simulation, > 10 (history + future need 10 s; default 60)")
    p.add_argument("--seed", type=number(SEED), default=0, help="recipe seed: same seed, same data (default 0)")
    p.add_argument("--urban-share", type=number(Bound(0.0, 1.0)), default=0.15,
                   help="share of simulations on urban networks (default 0.15)")
    p.add_argument("--urban", choices=["grid", "mixed"], default="grid",
                   help="urban networks: the urban-grid preset (default), or 'mixed': grids of random size, block "
                        "and lanes plus the converted nuPlan intersection")
    p.add_argument("--nuplan-share", type=number(Bound(0.0, 1.0)), default=0.25,
                   help="with --urban mixed: share of the urban simulations on the converted nuPlan intersection "
                        "(default 0.25)")
    p.add_argument("--workers", type=number(WORKERS), default=2, help="worker processes (default 2)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=execute)


def execute(args) -> int:
    from planners.data.collect import collect
    from planners.data.recipe import Recipe

    writable_dir(args.out)
    manifest = collect(Recipe(sims=args.sims, seed=args.seed, record_s=args.record, urban_share=args.urban_share,
                              urban=args.urban, nuplan_share=args.nuplan_share), args.out, args.workers,
                       progress=not args.quiet)
    print(f"{manifest['samples']} samples in {len(manifest['shards'])} shards, {manifest['wall_s']:.0f} s wall, "
          f"{manifest['samples_per_s_per_core']:.1f} samples/s per core -> {args.out}")
    return 0
