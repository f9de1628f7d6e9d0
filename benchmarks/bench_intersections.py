"""The intersection targets: learned egos that drive the signals, an adversary that tests them.

Run: python benchmarks/bench_intersections.py [--seeds 10] [-o runs/bench-intersections] [--workers 2]
         [--planners idm,diffusion-dit,diffusion-ssds] [--previous DIR] [--scenes intersection-grid,intersection-nuplan]
         [--retry-failed]
One batch (scene rollouts shared by every planner, resumable with the same -o) of every planner in
intersection-grid and intersection-nuplan, No-Adv and Adv. `--previous DIR` adds `diffusion-X@DIR/X.pt` for each
diffusion planner: earlier weights in the same invocation, with the same adversary and metric code. Prints the
Table 2 layout per scene and, per planner and mode, what fails: the multipliers that zeroed a run, red-light
crossings and at-fault collision types; then the targets with their measured values.
"""
from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

from scenarios.batch import BatchOptions, parse_grid, plan, run_batch
from scenarios.stress.table import format_table, load_records, summarise

SCENES = ("intersection-grid", "intersection-nuplan")


def planners_with_previous(planners: list[str], previous: Path | None) -> list[str]:
    out = list(planners)
    if previous is not None:
        for p in planners:
            if p.startswith("diffusion-") and "@" not in p:
                out.append(f"{p}@{previous / (p.removeprefix('diffusion-') + '.pt')}")
    return out


def breakdown(records: list[dict], mode: str) -> dict[str, Counter]:
    """Per planner: how many runs failed which multiplier, crossed on red, or had which at-fault collision."""
    out: dict[str, Counter] = {}
    for r in records:
        run = r.get(mode)
        if run is None:
            continue
        c = out.setdefault(r["planner"], Counter())
        c["runs"] += 1
        c["red light"] += bool(run.get("red_light"))
        c["at fault"] += bool(run.get("ego_at_fault"))
        c["not comfortable"] += not run.get("comfortable", True)
        c["ttc out of bound"] += not run.get("ttc_in_bound", True)
        for name, value in (run.get("multipliers") or {}).items():
            c[f"x {name} < 1"] += value < 1.0
        for kind in run.get("at_fault_types", ()):
            c[f"at fault: {kind}"] += 1
    return out


def targets(row: dict) -> list[tuple[str, str, bool]]:
    no, adv = row["no_adv"], row["adv"]
    drop = no["score"] - adv["score"]
    red_ok = 100.0 - no.get("red_light_pct", float("nan"))
    return [("No-Adv score >= 90", f"{no['score']:.1f}", no["score"] >= 90),
            ("No-Adv at fault <= 5 %", f"{no['ego_at_fault_pct']:.0f} %", no["ego_at_fault_pct"] <= 5),
            ("No-Adv runs without a red-light crossing >= 95 %", f"{red_ok:.0f} %", red_ok >= 95),
            ("Adv: adversary at fault <= 10 %", f"{adv['adversary_at_fault_pct']:.0f} %", adv["adversary_at_fault_pct"] <= 10),
            ("Adv: realism deviation <= 0.5", f"{adv['realism']:.2f}", adv["realism"] <= 0.5),
            ("Adv: score drop >= 10 points", f"{drop:.1f}", drop >= 10)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--planners", default="idm,diffusion-dit,diffusion-ssds")
    ap.add_argument("--previous", type=Path, default=None, help="directory with earlier dit.pt / ssds.pt to compare")
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("-o", "--out", type=Path, default=Path("runs/bench-intersections"))
    ap.add_argument("--retry-failed", action="store_true", help="run again the jobs the store has as failed")
    args = ap.parse_args()
    planners = planners_with_previous(args.planners.split(","), args.previous)
    grid = parse_grid({"name": "bench-intersections", "grid": {"scenarios": args.scenes.split(","),
                                                               "planners": planners, "seeds": args.seeds}},
                      args.out / "bench-intersections.toml")
    run_batch(grid, BatchOptions(out=args.out, workers=args.workers, retry_failed=args.retry_failed))
    records = load_records(args.out, {p.hash for p in plan(grid)})
    for scene in args.scenes.split(","):
        mine = [r for r in records if r.get("scenario") == scene]
        print()
        print(format_table(summarise(mine), f"{scene}: {args.seeds} seeds"))
        for mode in ("no_adv", "adv"):
            for planner, c in breakdown(mine, mode).items():
                parts = ", ".join(f"{k} {v}" for k, v in c.items() if k != "runs" and v)
                print(f"  {mode:<6} {planner:<40} {c['runs']} runs: {parts or 'nothing fails'}")
        for planner, row in summarise(mine).items():
            if row["scenes"]:
                for name, value, ok in targets(row):
                    print(f"  {planner:<40} {name:<52} {value:>8}  {'met' if ok else 'MISSED'}")


if __name__ == "__main__":
    main()
