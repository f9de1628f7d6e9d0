"""`sumo-bridge run`: one headless closed-loop run of a planner in a nominal scene."""
from __future__ import annotations

import sys
from pathlib import Path

from networks.errors import UserError

from .args import CLOCK_FLAGS, ROUTES_HELP, add_clock_flags, number, writable_dir

# flags that describe the nominal scene (None: not given, the default below); an OpenSCENARIO file brings its own
SCENE_FLAGS = ("network", "traffic_model", "lane_change", "seed", "duration", "density", "flow", "routes",
               *CLOCK_FLAGS)


def _scene_defaults() -> dict:
    from networks.presets import DEFAULT_NETWORK
    from sumo_bridge.traffic_models import DEFAULT_TRAFFIC_MODEL

    return {"network": DEFAULT_NETWORK, "traffic_model": DEFAULT_TRAFFIC_MODEL, "lane_change": "lc2013", "seed": 0,
            "duration": 20.0, "density": 18.0}


def add_parser(sub) -> None:
    from networks.presets import DEFAULT_NETWORK, PRESETS
    from networks.bounds import TIMEOUT_S
    from scenarios.scene_config import SCENE_BOUNDS as B
    from sumo_bridge.planner import DEFAULT_PLAN_TIMEOUT_S
    from sumo_bridge.traffic_models import DEFAULT_TRAFFIC_MODEL, LANE_CHANGE_MODELS, PROFILES

    p = sub.add_parser("run", help="one headless closed-loop run of a planner in a nominal scene",
                       description="Run a planner-driven ego in SUMO traffic, print the nuPlan-style score "
                                   "and write OUT/<run-id>/ (result.json, runlog.npz, fcd.xml).")
    p.add_argument("--network", default=None,
                   help=f"preset ({', '.join(PRESETS)}), a .net.xml, .osm, .xodr or .sumocfg path (its net-file; its "
                        f"route-files too, where --routes is not given), or a nuPlan map as MAP.gpkg@X,Y,R "
                        f"(default {DEFAULT_NETWORK})")
    p.add_argument("--planner", default="idm",
                   help="idm, keep-lane, diffusion-dit, diffusion-ssds, package.module:Class or remote://HOST:PORT (a "
                        "planner server in another process: docs/remote_planner.md; default idm)")
    p.add_argument("--traffic-model", default=None,
                   help=f"background car-following model: {', '.join(PROFILES)} (default {DEFAULT_TRAFFIC_MODEL})")
    p.add_argument("--lane-change", default=None, help=f"{' or '.join(LANE_CHANGE_MODELS)} (default lc2013)")
    p.add_argument("--seed", type=number(B["seed"]), default=None, help="SUMO and demand seed (default 0)")
    p.add_argument("--duration", type=number(B["duration"]), default=None, help="seconds of simulated time (default 20)")
    p.add_argument("--density", type=number(B["density"]), default=None, help="background vehicles per km per lane (default 18)")
    p.add_argument("--flow", type=number(B["flow"]), default=None,
                   help="background vehicles per hour per lane; overrides --density (k = q / v)")
    p.add_argument("--routes", default=None, metavar="FILE.rou.xml|RUN.sumocfg",
                   help=ROUTES_HELP)
    add_clock_flags(p, "default with a .sumocfg that brings its demand: auto")
    p.add_argument("--guidance", default=None, metavar="NAME|FILE",
                   help="ego guidance for the diffusion planners: a preset (defend, speed-band, keep-lane) or a TOML "
                        "file with a [guidance] table (sampler, energies)")
    p.add_argument("--scenario", default=None, metavar="FILE.xosc",
                   help="replay an OpenSCENARIO file instead (e.g. one `sumo-bridge export` wrote): its road, its "
                        "scripted vehicles non-reactive, the ego driven by --planner from the file's initial state; "
                        "the file gives the road, duration and seed, so the scene flags (--network, --duration, "
                        "--seed, --density, ...) are refused beside it")
    p.add_argument("-o", "--out", default="runs", help="output directory (default ./runs)")
    p.add_argument("--plan-timeout", type=number(TIMEOUT_S), default=None, metavar="SECONDS",
                   help="budget of each planner reset()/plan(); past it the ego brakes on a fallback for the rest "
                        f"of the run (a planner_timeout event; default {DEFAULT_PLAN_TIMEOUT_S:g}; with --timeout "
                        "at most half of it)")
    p.add_argument("--timeout", type=number(TIMEOUT_S), default=None, metavar="SECONDS",
                   help="wall-clock limit of the closed loop; the run then ends (reason timeout) and is scored "
                        "over what ran (default none)")
    p.add_argument("--gui", action="store_true", help="run live in sumo-gui through TraCI (needs a display)")
    p.add_argument("--quiet", action="store_true", help="no progress bar, only the score table")
    p.set_defaults(func=execute)


def execute(args) -> int:
    from scenarios.scene import SceneWorld
    from scenarios.scene_config import SceneConfig
    from sumo_bridge.guard import plan_budget

    from .args import demand, scenario_clock

    args.plan_timeout = plan_budget(args.timeout, args.plan_timeout)  # refused where --timeout cannot hold it
    if args.scenario is not None:
        return run_scenario_file(args)
    for key, value in _scene_defaults().items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    routes = demand(args.routes, [args.network])
    clock = scenario_clock(args, [args.network], routes, auto_ego=True)
    scn = SceneConfig(network=args.network, traffic_model=args.traffic_model, lane_change=args.lane_change,
                      duration=args.duration, seed=args.seed, density=args.density, flow=args.flow,
                      routes=routes, **clock)
    if args.gui:
        from scenarios.replay import have_display

        if not have_display():
            raise UserError("--gui: no display for sumo-gui (DISPLAY is not set); run headless and watch it "
                            "later with `sumo-bridge replay RUN --gui` where there is a display")
    if routes is not None:  # the user's demand against the network it will run on, before SUMO starts
        from networks.lanemap import LaneMap
        from networks.presets import resolve_network
        from networks.routes import check_route_files

        check_route_files(routes, LaneMap.from_net(resolve_network(args.network)),
                          "--routes" if args.routes is not None else "--network")
    writable_dir(args.out)
    world = SceneWorld.of(scn)
    _check_end(world.scene, args.network)
    return _run(world, args, gui=args.gui)


def _check_end(scene, network: str) -> None:
    """A run on a .sumocfg's clock ends by the configuration's <time><end>, as `sumo` would stop there."""
    from networks.sumocfg import is_sumocfg, read_sumocfg

    if not is_sumocfg(network) or scene.scenario.routes is None:
        return
    end = read_sumocfg(network).end
    stop = scene.ego_depart + scene.scenario.duration
    if end is not None and stop > end:
        raise UserError(f"the run ends at {stop:g} s (the ego departs at {scene.ego_depart:g} s, then "
                        f"{scene.scenario.duration:g} s) after the configuration's end at {end:g} s: give a shorter "
                        "--duration or an earlier --begin / --ego")


def run_scenario_file(args) -> int:
    """`run --scenario`: the .xosc's road and script, the ego under --planner (scenarios.openscenario.replay)."""
    from scenarios.openscenario.replay import ScriptWorld

    given = [f"--{key.replace('_', '-')}" for key in SCENE_FLAGS if getattr(args, key) is not None]
    given += ["--gui"] if args.gui else []
    if given:
        raise UserError(f"--scenario: {', '.join(given)} {'does' if len(given) == 1 else 'do'} not apply to a "
                        "scenario replay (the file gives its road, duration, seed and vehicles)")
    writable_dir(args.out)
    return _run(ScriptWorld.of(args.scenario), args, desc="scenario")


def _run(world, args, **options) -> int:
    """One closed-loop run in `world`: the world's warnings (an ego start or lane the road cannot offer,
    clamped) on stderr before it starts, as result.json keeps them; the score table and run directory on
    stdout after it; a note on stderr where the run reached its --timeout."""
    from networks.errors import warn
    from scenarios.closed_loop import RunSetup, run
    from scenarios.report import score_table

    from scenarios.scene import EgoNotInserted

    for warning in world.warnings:
        warn(warning)
    try:
        outcome = run(RunSetup(world, args.planner, args.guidance, plan_timeout=args.plan_timeout,
                               timeout=args.timeout, progress=not args.quiet, **options), args.out)
    except EgoNotInserted as err:  # no room where the ego departs (a demand's vehicle held back by a queue)
        raise UserError(f"{err}; try another --seed, --ego or --begin") from None
    print(score_table(outcome.result))
    print(f"run directory: {outcome.run_dir}")
    if outcome.result["end_reason"] == "timeout":
        print(f"sumo-bridge: note: the run reached its --timeout of {args.timeout:g} s after "
              f"{outcome.result['duration_s']:.1f} s of simulated time; scored over what ran", file=sys.stderr)
    return 0
