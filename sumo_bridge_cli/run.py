"""`sumo-bridge run`: one headless closed-loop run of a planner in a nominal scene."""
from __future__ import annotations

from pathlib import Path

from networks.errors import UserError


def add_parser(sub) -> None:
    from networks.presets import DEFAULT_NETWORK, PRESETS
    from sumo_bridge.traffic_models import DEFAULT_TRAFFIC_MODEL, LANE_CHANGE_MODELS, PROFILES

    p = sub.add_parser("run", help="one headless closed-loop run of a planner in a nominal scene",
                       description="Run a planner-driven ego in SUMO traffic, print the nuPlan-style score "
                                   "and write OUT/<run-id>/ (result.json, runlog.npz, fcd.xml).")
    p.add_argument("--network", default=DEFAULT_NETWORK,
                   help=f"preset ({', '.join(PRESETS)}), a .net.xml path, or a nuPlan map as MAP.gpkg@X,Y,R "
                        f"(default {DEFAULT_NETWORK})")
    p.add_argument("--planner", default="idm",
                   help="idm, keep-lane, diffusion-dit, diffusion-ssds or package.module:Class (default idm)")
    p.add_argument("--traffic-model", default=DEFAULT_TRAFFIC_MODEL,
                   help=f"background car-following model: {', '.join(PROFILES)} (default {DEFAULT_TRAFFIC_MODEL})")
    p.add_argument("--lane-change", default="lc2013", help=f"{' or '.join(LANE_CHANGE_MODELS)} (default lc2013)")
    p.add_argument("--seed", type=int, default=0, help="SUMO and demand seed (default 0)")
    p.add_argument("--duration", type=float, default=20.0, help="seconds of simulated time (default 20)")
    p.add_argument("--density", type=float, default=18.0, help="background vehicles per km per lane (default 18)")
    p.add_argument("--flow", type=float, default=None,
                   help="background vehicles per hour per lane; overrides --density (k = q / v)")
    p.add_argument("--guidance", default=None, metavar="FILE",
                   help="TOML file with a [guidance] table (sampler, energies) for the diffusion planners")
    p.add_argument("-o", "--out", default="runs", help="output directory (default ./runs)")
    p.add_argument("--gui", action="store_true", help="run live in sumo-gui through TraCI (needs a display)")
    p.add_argument("--quiet", action="store_true", help="no progress bar, only the score table")
    p.set_defaults(func=execute)


def execute(args) -> int:
    from scenarios.nominal import NominalScenario
    from scenarios.report import score_table
    from scenarios.runner import run_nominal

    if args.duration <= 0:
        raise UserError(f"--duration must be positive, got {args.duration}")
    if args.density < 0:
        raise UserError(f"--density must be >= 0, got {args.density}")
    if args.flow is not None and args.flow < 0:
        raise UserError(f"--flow must be >= 0, got {args.flow}")
    scn = NominalScenario(network=args.network, traffic_model=args.traffic_model, lane_change=args.lane_change,
                          duration=args.duration, seed=args.seed, density=args.density, flow=args.flow)
    if args.guidance is not None and not Path(args.guidance).is_file():
        raise UserError(f"guidance file {args.guidance} does not exist")
    outcome = run_nominal(scn, planner=args.planner, out=args.out, progress=not args.quiet, gui=args.gui,
                          guidance=args.guidance)
    print(score_table(outcome.result))
    print(f"run directory: {outcome.run_dir}")
    return 0
