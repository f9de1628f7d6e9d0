"""`sumo-bridge stress`: planners against a guided diffusion adversary, No-Adv vs Adv - a batch front end.

The flags build a grid (scenarios x planners x seeds, and any traffic models or networks asked for)
that the batch engine runs into OUT/results.sqlite; the Table 2 layout is then built from the store.
"""
from __future__ import annotations

import json
from pathlib import Path

from networks.bounds import TIMEOUT_S, WORKERS, Bound
from networks.errors import UserError
from networks.files import write_text_atomic

from .args import ROUTES_HELP, add_clock_flags, demand, number, scenario_clock, writable_dir

DEFAULT_PLANNERS = ["idm", "diffusion-dit"]


def add_parser(sub) -> None:
    from scenarios.batch.grid import MAX_RUNS
    from scenarios.scene_config import SCENE_BOUNDS

    p = sub.add_parser("stress", help="stress-test planners against a diffusion adversary (No-Adv vs Adv table)",
                       description="Run each planner in each scenario without (No-Adv) and with (Adv) a guided "
                                   "diffusion adversary chosen by the scenario's rule, print the paper's Table 2 "
                                   "layout (overall, per kind, per varied factor) and keep every job in "
                                   "OUT/results.sqlite, run directories under OUT/runs. It runs on the batch "
                                   "engine: each scene's nominal rollout is computed once for all planners, "
                                   "re-running with the same -o resumes, and `sumo-bridge report OUT` prints the "
                                   "table again. With no arguments: one scene of each kind for idm and "
                                   "diffusion-dit.")
    p.add_argument("--planner", action="append", default=None,
                   help="planner(s), repeatable or comma-separated: idm, keep-lane, diffusion-dit, diffusion-ssds, "
                        "package.module:Class, remote://HOST:PORT (default idm,diffusion-dit)")
    p.add_argument("--scenarios", action="append", default=None,
                   help="library names, kinds (cut_in, lead_brake, combined, intersection), globs (cut-in-*) or "
                        "TOML paths, comma-separated (default: cut-in-straight, lead-brake-straight, "
                        "combined-straight, intersection-grid)")
    p.add_argument("--traffic-model", action="append", default=None, metavar="A,B",
                   help="SUMO traffic model(s) replacing each scene's own (idm, eidm, krauss, acc, w99, ...)")
    p.add_argument("--network", action="append", default=None, metavar="NET",
                   help="network(s) replacing each scene's own: presets, .net.xml, .osm, .xodr or .sumocfg files or "
                        "MAP.gpkg@X,Y,R; the ego drives the network's longest car route (motorways first), an "
                        "on-ramp scene starts before its merge, an ego_start or ego_lane the route cannot offer is "
                        "clamped with a warning")
    p.add_argument("--routes", default=None, metavar="FILE.rou.xml|RUN.sumocfg", help=ROUTES_HELP)
    add_clock_flags(p, "default: each scene places its own ego")
    p.add_argument("--guidance", action="append", default=None, metavar="G,G",
                   help="ego guidance for the diffusion planners, one table row each: none (unguided), a preset "
                        "(defend, speed-band, keep-lane) or a [guidance] TOML file; e.g. --guidance none,defend")
    p.add_argument("--seeds", type=number(Bound(1, MAX_RUNS, integer=True)), default=1, help="the first N seeds of each scenario (default 1)")
    p.add_argument("--duration", type=number(SCENE_BOUNDS["duration"]), default=None, help="override every scenario's duration (s)")
    p.add_argument("--engine", choices=("local", "ray"), default="local",
                   help="local process pool (default) or Ray")
    p.add_argument("--address", default=None,
                   help="Ray cluster address (e.g. ray://host:10001 or auto); default: start a local instance")
    p.add_argument("--workers", type=number(WORKERS), default=2, help="parallel jobs (default 2)")
    p.add_argument("--timeout", type=number(TIMEOUT_S), default=None,
                   help="per-job timeout in seconds (default 120 + 20 x the scene's duration)")
    p.add_argument("--plan-timeout", type=number(TIMEOUT_S), default=None, metavar="SECONDS",
                   help="budget of each ego planner reset()/plan(); past it the ego brakes on a fallback for the "
                        "rest of the run (default 30, at most a quarter of the job timeout)")
    p.add_argument("--retry-failed", action="store_true", help="run again the jobs the store has as failed")
    p.add_argument("--list", action="store_true", help="list the scenario library and exit")
    p.add_argument("-o", "--out", default="runs/stress", help="output directory (default ./runs/stress)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--export", nargs="?", const="at-fault", default=None, choices=("at-fault", "all"),
                   help="after the batch, write OUT/scenarios/<job>/ (scenario.xosc + road.xodr) for every Adv run "
                        "whose ego had an at-fault collision (or every Adv run: --export all), from the store")
    from .report import add_html_flags

    add_html_flags(p, workers=False)  # --html, --max-gifs: the store's report and site in OUT/report
    p.set_defaults(func=execute)


def _split(values: list[str] | None) -> list[str] | None:
    if values is None:
        return None
    return [v.strip() for item in values for v in item.split(",") if v.strip()]


def _network(text: str) -> str:
    """A --network value parsed at the edge: files made absolute (named from where the command runs)."""
    from networks.reference import NetworkRef

    try:
        return str(NetworkRef.parse(text))
    except UserError as err:
        raise UserError(f"--network: {err}") from None


def stress_grid(args) -> dict:
    """The grid table the flags stand for (factors left out keep each scene's own values)."""
    from scenarios.stress.spec import DEFAULT_SET

    # scene files are named relative to where the command runs, not to the grid the flags become (under -o)
    scenes = [str(Path(t).expanduser().absolute()) if t.endswith(".toml") or "/" in t else t
              for t in _split(args.scenarios) or []]
    grid: dict = {"scenarios": scenes or list(DEFAULT_SET),
                  "planners": _split(args.planner) or DEFAULT_PLANNERS, "seeds": args.seeds}
    if args.duration is not None:
        grid["duration"] = args.duration
    if args.traffic_model:
        grid["traffic_models"] = _split(args.traffic_model)
    if args.network:  # files named relative to where the command runs, too
        grid["networks"] = [_network(n) for n in _split(args.network)]
    routes = demand(args.routes, grid.get("networks", []))
    if routes is not None:
        grid["routes"] = [routes]
    for key, value in scenario_clock(args, grid.get("networks", []), routes, auto_ego=False).items():
        grid[key] = ("auto" if value is None else value) if key == "warmup" else \
            ",".join(value) if key == "ego_route" else value
    if args.guidance is not None:  # names and files, resolved (and checked) by the grid
        grid["guidance"] = [g if g == "none" or "/" not in g and not Path(g).is_file() else str(Path(g).resolve())
                            for g in _split(args.guidance)]
    return grid


def execute(args) -> int:
    from scenarios.batch import BatchOptions, parse_grid, plan, run_batch
    from scenarios.stress.spec import library_names, load_scenario
    from scenarios.stress.table import load_records, stress_report

    if args.list:
        for name in library_names():
            s = load_scenario(name)
            print(f"{name:<26} {s.kind:<13} {s.scene.network:<20} {s.description}")
        return 0
    if args.address and args.engine != "ray":
        raise UserError("--address needs --engine ray")
    out = Path(args.out)
    if (out / "stress.jsonl").is_file():
        raise UserError(f"{out} holds a stress.jsonl from an older sumo-bridge, which this version does not read; "
                        f"re-run into a new directory (-o) or remove {out / 'stress.jsonl'}")
    from .report import html_options

    html = html_options(args)
    grid_table = stress_grid(args)
    data = {"name": "stress", "grid": grid_table}
    if args.plan_timeout is not None:
        data["batch"] = {"plan_timeout_s": args.plan_timeout}
    text = json.dumps({"batch": data["batch"], "grid": grid_table} if "batch" in data else grid_table, indent=1)
    grid = parse_grid(data, out / "stress.grid.toml", text)
    writable_dir(out)
    summary = run_batch(grid, BatchOptions(out=out, engine=args.engine, address=args.address, workers=args.workers,
                                           quiet=args.quiet, retry_failed=args.retry_failed,
                                           timeout_s=args.timeout))
    mine = {p.hash for p in plan(grid)}  # this invocation's jobs (the store may hold others)
    records = load_records(out, mine)
    text, numbers = stress_report(records, f"{len(mine)} job(s) in {out}")
    print(text)
    write_text_atomic(out / "table.txt", text + "\n")
    write_text_atomic(out / "summary.json", json.dumps(numbers, indent=2, default=float))
    told: set[tuple] = set()
    for r in records:
        if "skipped" in r:
            print(f"skipped {r['scenario']} seed {r['seed']}: {r['skipped']}")
        elif "selection" in r and (r["scenario"], r["seed"]) not in told:  # the same for every planner
            told.add((r["scenario"], r["seed"]))
            print(f"adversary {r['scenario']} seed {r['seed']}: {r['selection']['reason']}")
        elif "error" in r:
            print(f"failed ({r['error_kind']}) {r['scenario']} seed {r['seed']} {r['planner']}: {r['error']}")
    print(summary.line())
    print(f"tables: {out / 'table.txt'}; runs: {out / 'runs'}; again: sumo-bridge report {out}")
    if args.export:
        from scenarios.openscenario.batch import export_store

        done = export_store(out, args.export)
        print(f"scenarios: {len(done)} Adv run(s) exported to {out / 'scenarios'} (sumo-bridge run --scenario "
              f"{out / 'scenarios'}/<job>/scenario.xosc)")
    if args.html:
        from scenarios.report_html import build_html_report

        print(build_html_report(out, **html)[1].line())  # the workers are --workers
    return 1 if summary.failed else 0
