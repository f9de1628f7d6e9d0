"""`sumo-bridge guidance-eval`: energies x samplers on held-out SUMO scenes (goal rates, energy, jerk, latency)."""
from __future__ import annotations

from networks.bounds import SEED, Bound

from .args import number, writable_dir


def add_parser(sub) -> None:
    p = sub.add_parser("guidance-eval", help="evaluate DPS / DAPSE guidance on held-out SUMO scenes",
                       description="For each energy and sampler on the held-out shards of a data directory: how "
                                   "often the goal is met, energy before/after, deviation from the unguided sample, "
                                   "jerk and latency; writes OUT/guidance_eval.json and the DAPSE figure "
                                   "OUT/dapse_speed_<weights>.png.")
    p.add_argument("--data", default=None, help="data directory made by `sumo-bridge collect` (held-out shards)")
    p.add_argument("--weights", action="append", default=None,
                   help="checkpoint(s), comma-separated or repeated (default: shipped dit.pt and ssds.pt)")
    p.add_argument("-o", "--out", default="guidance-eval", help="output directory (default ./guidance-eval)")
    p.add_argument("--scenes", type=number(Bound(1, 100_000, integer=True)), default=40, help="held-out scenes to evaluate (default 40)")
    p.add_argument("--seed", type=number(SEED), default=0)
    p.add_argument("--threads", type=number(Bound(1, 1024, integer=True)), default=2, help="torch CPU threads (default 2)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=execute)


def execute(args) -> int:
    import torch

    from planners.guidance.eval import format_table, run_eval

    writable_dir(args.out)
    torch.set_num_threads(max(1, args.threads))
    weights = [w for item in (args.weights or []) for w in item.split(",") if w]
    result = run_eval(args.data, weights or None, args.out, args.scenes, progress=not args.quiet, seed=args.seed)
    print(format_table(result))
    print(f"wrote {args.out}/guidance_eval.json")
    return 0
