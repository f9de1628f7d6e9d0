"""`sumo-bridge export`: a run directory as an OpenSCENARIO 1.2 scenario and its OpenDRIVE road."""
from __future__ import annotations

from networks.bounds import Bound

from .args import number, writable_dir


def add_parser(sub) -> None:
    from scenarios.openscenario.export import BACKGROUND_MODES, NEAR_RADIUS_M

    p = sub.add_parser("export", help="write a run as OpenSCENARIO (scenario.xosc) + OpenDRIVE (road.xodr)",
                       description="Write DIR/scenario.xosc (OpenSCENARIO 1.2: the entities with their sizes, the "
                                   "ego's initial state and route, every other vehicle's driven trajectory as a "
                                   "timed FollowTrajectoryAction, the run's end as the stop trigger) and "
                                   "DIR/road.xodr (the run's network through netconvert). Replay it with "
                                   "`sumo-bridge run --scenario DIR/scenario.xosc --planner P`.")
    p.add_argument("run", metavar="RUN", help="a run directory (of `sumo-bridge run`, or runs/<job>/adv of a batch)")
    p.add_argument("-o", "--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--background", choices=BACKGROUND_MODES, default="near",
                   help="background vehicles to script: all, those within --radius of the ego at some step "
                        "(near, default) or none")
    p.add_argument("--radius", type=number(Bound(0.0, 1e5)), default=NEAR_RADIUS_M,
                   help=f"metres for --background near (default {NEAR_RADIUS_M:g})")
    p.set_defaults(func=execute)


def execute(args) -> int:
    from scenarios.openscenario.export import export_run

    writable_dir(args.out)
    ex = export_run(args.run, args.out, args.background, args.radius)
    print(f"{ex.xosc} ({len(ex.entities)} entities), {ex.xodr}")
    return 0
