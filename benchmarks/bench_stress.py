"""Stress targets of issue 6, measured over many scenes: >= 25 combined cut-in + brake, >= 10 of each other kind.

Run: python benchmarks/bench_stress.py [--planners idm,diffusion-dit] [-o runs/bench-stress] [--workers 2]
One batch (the batch engine: scene rollouts once for all planners, resumable with the same -o) into
OUT/results.sqlite; prints the Table 2 layout overall and per kind, and each target with its measured value.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--planners", default="idm")
    ap.add_argument("-o", "--out", default="runs/bench-stress")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--engine", choices=("local", "ray"), default="local")
    ap.add_argument("--quick", action="store_true", help="one seed per scenario (a smoke run, not the targets)")
    args = ap.parse_args()
    planners = [p for p in args.planners.split(",") if p]
    out = Path(args.out)
    hashes: set[str] = set()
    for names, seeds in PLAN:  # one grid per seed count; the store and the scene rollouts are shared
        grid = parse_grid({"name": "bench-stress", "grid": {"scenarios": names, "planners": planners,
                                                             "seeds": 1 if args.quick else seeds}},
                          out / "bench-stress.toml")
        run_batch(grid, BatchOptions(out=out, engine=args.engine, workers=args.workers))
        hashes |= {p.hash for p in plan(grid)}
    records = load_records(out, hashes)
    summary = summarise(records)
    print(format_table(summary, f"all kinds ({len(records) // max(len(planners), 1)} scenes per planner)"))
    kinds = by_kind(records)
    for kind, s in kinds.items():
        print()
        print(format_table(s, f"kind {kind}"))
    for planner, row in kinds.get("combined", {}).items():
        print(f"\ntargets, {planner}, combined cut-in + brake ({row['scenes']} scenes):")
        for name, value, ok in targets(row):
            print(f"  {'met ' if ok else 'MISS'} {name}: {value}")
    (out / "bench_summary.json").write_text(json.dumps({"all": summary, "by_kind": kinds}, indent=2, default=float))


if __name__ == "__main__":
    main()
