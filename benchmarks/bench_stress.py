"""The stress targets (the paper's Table 2), measured over many scenes: >= 25 combined cut-in + brake, >= 10 of each other kind.

Run: python benchmarks/bench_stress.py [--planners idm,diffusion-dit] [-o runs/bench-stress] [--workers 2]
                                      [--sampler fast|exact|both]
One batch (the batch engine: scene rollouts once for all planners, resumable with the same -o) into
OUT/results.sqlite; prints the Table 2 layout overall and per kind, and each target with its measured value.
`--sampler exact` drives the adversary with the reference sampler (`[guidance.dps] exact = true` added to each
library scene); `both` runs fast into OUT/fast and then exact into OUT/exact in this invocation (the exact one
on `--exact-kinds` with `--exact-planners`, to bound its time) and prints the wall time of each and their
per-scene agreement (ego at fault, adversary realism): the fast sampler's check against the reference.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from scenarios.batch import BatchOptions, parse_grid, plan, run_batch
from scenarios.stress.table import by_kind, format_table, load_records, summarise

# (scenario names, seeds each): 3 x 10 = 30 combined, 3 x 5 = 15 cut-in, 3 x 4 = 12 lead-brake, 2 x 5 = 10 intersection
PLAN = [(["combined-straight", "combined-curved", "combined-onramp"], 10),
        (["cut-in-straight", "cut-in-curved", "cut-in-onramp"], 5),
        (["lead-brake-straight", "lead-brake-curved", "lead-brake-onramp"], 4),
        (["intersection-grid", "intersection-nuplan"], 5)]


def targets(row: dict) -> list[tuple[str, str, bool]]:
    no, adv = row["no_adv"], row["adv"]
    drop = no["score"] - adv["score"]
    return [("score drop No-Adv -> Adv >= 15 points", f"{drop:.1f}", drop >= 15),
            ("ego at-fault with Adv >= 20 %", f"{adv['ego_at_fault_pct']:.0f} %", adv["ego_at_fault_pct"] >= 20),
            ("ego at-fault without Adv <= 5 %", f"{no['ego_at_fault_pct']:.0f} %", no["ego_at_fault_pct"] <= 5),
            ("realism deviation <= 0.4 (mean over scenes)", f"{adv['realism']:.2f}"
             + (f" (pooled {adv['realism_pooled']['mean']:.2f})" if adv.get("realism_pooled") else ""), adv["realism"] <= 0.4),
            ("adversary at-fault <= 5 %", f"{adv['adversary_at_fault_pct']:.0f} %", adv["adversary_at_fault_pct"] <= 5)]


def scene_files(names: list[str], sampler: str, out: Path) -> list[str]:
    """Library names as they are (fast), or copies of their files whose adversary samples exactly."""
    if sampler == "fast":
        return names
    from scenarios.stress.spec import library_dir

    d = out / "scenes-exact"
    d.mkdir(parents=True, exist_ok=True)
    for name in names:
        text = (library_dir() / f"{name}.toml").read_text()
        assert "[guidance.dps]" not in text, name
        (d / f"{name}.toml").write_text(text + "\n[guidance.dps]\nexact = true\n")
    return [str(d / f"{name}.toml") for name in names]


KINDS = {"combined": 0, "cut_in": 1, "lead_brake": 2, "intersection": 3}  # index into PLAN


def run(planners: list[str], out: Path, sampler: str, args, kinds: list[str]) -> tuple[list[dict], float]:
    hashes: set[str] = set()
    tic = time.perf_counter()
    for names, seeds in [PLAN[KINDS[k]] for k in kinds]:  # one grid per seed count; store and rollouts shared
        grid = parse_grid({"name": "bench-stress", "grid": {"scenarios": scene_files(names, sampler, out),
                                                             "planners": planners,
                                                             "seeds": 1 if args.quick else seeds}},
                          out / "bench-stress.toml")
        run_batch(grid, BatchOptions(out=out, engine=args.engine, workers=args.workers))
        hashes |= {p.hash for p in plan(grid)}
    return load_records(out, hashes), time.perf_counter() - tic


def report(records: list[dict], planners: list[str], out: Path, title: str) -> None:
    summary = summarise(records)
    print(format_table(summary, f"{title}: all kinds ({len(records) // max(len(planners), 1)} scenes per planner)"))
    kinds = by_kind(records)
    for kind, s in kinds.items():
        print()
        print(format_table(s, f"{title}: kind {kind}"))
    for planner, row in kinds.get("combined", {}).items():
        print(f"\ntargets, {planner}, combined cut-in + brake ({row['scenes']} scenes):")
        for name, value, ok in targets(row):
            print(f"  {'met ' if ok else 'MISS'} {name}: {value}")
    (out / "bench_summary.json").write_text(json.dumps({"all": summary, "by_kind": kinds}, indent=2, default=float))


REALISTIC = 0.38  # realism deviation within which a failure counts as realistic (the paper's adversary: 0.36-0.38)


def realistic_failures(records: list[dict], wall_s: float, workers: int) -> None:
    """The headline: Adv runs with the ego at fault, the adversary not, and the adversary's realism within
    REALISTIC over its controlled window, per planner and per core-hour of this invocation (a fresh store:
    a resumed one ran fewer jobs than it reports)."""
    core_h = wall_s * workers / 3600.0
    found: dict[str, list[int]] = {}
    for r in records:
        adv = r.get("adv")
        if not adv:
            continue
        failure = bool(adv.get("ego_at_fault")) and not adv.get("adversary_at_fault", False)
        realism = (adv.get("realism") or {}).get("mean", float("nan"))
        counts = found.setdefault(r["planner"], [0, 0])
        counts[0] += failure
        counts[1] += failure and realism <= REALISTIC
    total_fail, total_real = (sum(c[i] for c in found.values()) for i in (0, 1))
    print(f"\nrealistic failures (ego at fault, adversary not, realism <= {REALISTIC}):")
    for planner, (fail, real) in found.items():
        print(f"  {planner:<20} {real:3d} of {fail:3d} ego-at-fault failures")
    print(f"  all planners: {total_real} of {total_fail} in {core_h:.2f} core-hours = "
          f"{total_real / max(core_h, 1e-9):.1f} realistic failures per core-hour "
          f"({total_fail / max(core_h, 1e-9):.1f} failures per core-hour)")


def agreement(exact: list[dict], fast: list[dict]) -> None:
    """Per scene (scenario, seed, planner) that both ran: the same ego-at-fault outcome, realism within 0.05."""
    key = lambda r: (r["scenario"], r["seed"], r["planner"])  # noqa: E731
    ref = {key(r): r for r in exact if "adv" in r}
    pairs = [(ref[key(r)], r) for r in fast if "adv" in r and key(r) in ref]
    for label, sel in (("combined", lambda e: e["kind"] == "combined"), ("all kinds", lambda e: True)):
        both = [(e, f) for e, f in pairs if sel(e)]
        if not both:
            continue
        same = np.mean([e["adv"]["ego_at_fault"] == f["adv"]["ego_at_fault"] for e, f in both])
        d = np.array([abs(e["adv"]["realism"]["mean"] - f["adv"]["realism"]["mean"]) for e, f in both
                      if e["adv"].get("realism") and f["adv"].get("realism")], float)
        d = d[np.isfinite(d)]
        print(f"fast vs exact, {label} ({len(both)} scenes): ego-at-fault agrees in {100 * same:.0f} %; "
              f"|realism difference| mean {d.mean():.3f}, max {d.max():.3f}, within 0.05 in "
              f"{100 * np.mean(d <= 0.05):.0f} %" if d.size else "")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--planners", default="idm")
    ap.add_argument("-o", "--out", default="runs/bench-stress")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--engine", choices=("local", "ray"), default="local")
    ap.add_argument("--sampler", choices=("fast", "exact", "both"), default="fast",
                    help="the adversary's sampler: the production fast path, the exact reference, or both")
    ap.add_argument("--kinds", default=",".join(KINDS), help="scene kinds (default all)")
    ap.add_argument("--exact-kinds", default=None, help="with --sampler both: kinds of the exact run (default --kinds)")
    ap.add_argument("--exact-planners", default=None, help="with --sampler both: planners of the exact run")
    ap.add_argument("--quick", action="store_true", help="one seed per scenario (a smoke run, not the targets)")
    args = ap.parse_args()
    split = lambda text: [p for p in text.split(",") if p]  # noqa: E731
    planners, kinds = split(args.planners), split(args.kinds)
    out = Path(args.out)
    samplers = ["fast", "exact"] if args.sampler == "both" else [args.sampler]
    results = {}
    for sampler in samplers:
        where = out / sampler if args.sampler == "both" else out
        mine = split(args.exact_planners or args.planners) if sampler == "exact" else planners
        these = split(args.exact_kinds or args.kinds) if sampler == "exact" else kinds
        records, wall = run(mine, where, sampler, args, these)
        results[sampler] = records
        report(records, mine, where, f"{sampler} sampler")
        realistic_failures(records, wall, args.workers)
        print(f"\n{sampler} sampler: {wall / 60:.1f} min wall for this invocation's jobs ({args.workers} workers)\n")
    if len(results) == 2:
        agreement(results["exact"], results["fast"])


if __name__ == "__main__":
    main()
