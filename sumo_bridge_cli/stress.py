"""`sumo-bridge stress`: the main job - planners against a guided diffusion adversary, No-Adv vs Adv."""
from __future__ import annotations

import json
from pathlib import Path

from networks.errors import UserError

DEFAULT_PLANNERS = ["idm", "diffusion-dit"]


def add_parser(sub) -> None:
    p = sub.add_parser("stress", help="stress-test planners against a diffusion adversary (No-Adv vs Adv table)",
                       description="Run each planner in each scenario without (No-Adv) and with (Adv) a guided "
                                   "diffusion adversary chosen by the scenario's rule, print the paper's Table 2 "
                                   "layout and write one run directory per run under OUT/runs. Re-running with the "
                                   "same -o resumes. With no arguments: one scene of each kind for idm and "
                                   "diffusion-dit.")
    p.add_argument("--planner", action="append", default=None,
                   help="planner(s), repeatable or comma-separated: idm, keep-lane, diffusion-dit, diffusion-ssds, "
                        "package.module:Class (default idm,diffusion-dit)")
    p.add_argument("--scenarios", action="append", default=None,
                   help="library names, kinds (cut_in, lead_brake, combined, intersection), globs (cut-in-*) or "
                        "TOML paths, comma-separated (default: cut-in-straight, lead-brake-straight, "
                        "combined-straight, intersection-grid)")
    p.add_argument("--guidance", default=None, metavar="FILE",
                   help="[guidance] TOML for the ego's diffusion planner (e.g. planners/guidance/presets/keep-lane.toml)")
    p.add_argument("--seeds", type=int, default=1, help="the first N seeds of each scenario (default 1)")
    p.add_argument("--duration", type=float, default=None, help="override every scenario's duration (s)")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--list", action="store_true", help="list the scenario library and exit")
    p.add_argument("-o", "--out", default="runs/stress", help="output directory (default ./runs/stress)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=execute)


def _split(values: list[str] | None) -> list[str] | None:
    if values is None:
        return None
    return [v.strip() for item in values for v in item.split(",") if v.strip()]


def execute(args) -> int:
    from scenarios.batch.grid import check_planner
    from scenarios.stress.spec import library_names, load_scenario, resolve_scenarios
    from scenarios.stress.suite import SuiteOptions, by_kind, format_table, run_suite, summarise

    if args.list:
        for name in library_names():
            s = load_scenario(name)
            print(f"{name:<26} {s.kind:<13} {s.scene.network:<20} {s.description}")
        return 0
    if args.seeds < 1:
        raise UserError(f"--seeds must be >= 1, got {args.seeds}")
    if args.workers < 1:
        raise UserError(f"--workers must be >= 1, got {args.workers}")
    planners = _split(args.planner) or DEFAULT_PLANNERS
    for planner in planners:
        check_planner("--planner", planner)
    scenarios = resolve_scenarios(_split(args.scenarios))
    if args.guidance is not None and not Path(args.guidance).is_file():
        raise UserError(f"guidance file {args.guidance} does not exist")
    opts = SuiteOptions(planners, scenarios, list(range(args.seeds)), Path(args.out), args.workers,
                        not args.quiet, args.duration, args.guidance)
    records = run_suite(opts)
    summary = summarise(records)
    table = format_table(summary, f"{len(scenarios)} scenario(s) x {args.seeds} seed(s)")
    kinds = by_kind(records)
    per_kind = "\n\n".join(format_table(s, f"kind {k}") for k, s in kinds.items())
    print(table)
    out = Path(args.out)
    (out / "table.txt").write_text(table + "\n\n" + per_kind + "\n")
    (out / "summary.json").write_text(json.dumps({"all": summary, "by_kind": kinds}, indent=2))
    skipped = [r for r in records if "skipped" in r]
    for r in skipped:
        print(f"skipped {r['scenario']} seed {r['seed']}: {r['skipped']}")
    failed = [r for r in records if "error" in r]
    for r in failed:
        print(f"failed {r['scenario']} seed {r['seed']} {r['planner']}: {r['error']}")
    print(f"per-kind tables: {out / 'table.txt'}; runs: {out / 'runs'}")
    return 1 if failed else 0
