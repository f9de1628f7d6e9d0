"""`sumo-bridge batch GRID.toml`: every run of a grid, on a local process pool or Ray, into a store."""
from __future__ import annotations

from pathlib import Path

from networks.bounds import TIMEOUT_S, WORKERS

from .args import number, writable_dir


def add_parser(sub) -> None:
    p = sub.add_parser("batch", help="run a grid of experiments (local processes or Ray) into a results store",
                       description="Run every configuration of a grid file (networks x traffic models x planners "
                                   "x scenarios x seeds). Results go to OUT/results.sqlite (one row per run, keyed "
                                   "by the hash of its configuration) and run directories to OUT/runs/. Running "
                                   "the same command again resumes: finished runs are not redone.")
    p.add_argument("grid", help="grid file (TOML); see scenarios/grids/example.toml")
    p.add_argument("-o", "--out", default=None, help="batch directory (default ./runs/<grid name>)")
    p.add_argument("--engine", choices=("local", "ray"), default="local",
                   help="local process pool (default) or Ray")
    p.add_argument("--address", default=None,
                   help="Ray cluster address (e.g. ray://host:10001 or auto); default: start a local instance")
    p.add_argument("--workers", type=number(WORKERS), default=None, help="parallel runs (default: one per CPU)")
    p.add_argument("--timeout", type=number(TIMEOUT_S), default=None,
                   help="per-run timeout in seconds (default: the grid's, else 60 + 10 x duration)")
    p.add_argument("--retry-failed", action="store_true", help="run again the runs the store has as failed")
    p.add_argument("--quiet", action="store_true", help="no progress bar, only the summary line")
    p.set_defaults(func=execute)


def execute(args) -> int:
    from networks.errors import UserError
    from scenarios.batch import BatchOptions, load_grid, run_batch

    if args.address and args.engine != "ray":
        raise UserError("--address needs --engine ray")
    grid = load_grid(args.grid)
    out = writable_dir(Path(args.out) if args.out else Path("runs") / grid.name)
    summary = run_batch(grid, BatchOptions(out=out, engine=args.engine, address=args.address, workers=args.workers,
                                           quiet=args.quiet, retry_failed=args.retry_failed,
                                           timeout_s=args.timeout))
    print(summary.line())
    return 0
