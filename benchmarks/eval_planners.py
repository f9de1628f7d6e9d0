"""Closed-loop evaluation of planners on nominal generated highways, seeded, in parallel processes.

Run: python benchmarks/eval_planners.py [--planners idm,diffusion-dit,diffusion-ssds] [--runs 50]
         [--duration 15] [--workers 2]
Prints per planner: mean score (x100) with a 95 % interval, ego-at-fault collision rate, any-collision rate,
progress ratio, planner faults and mean plan latency, all measured in this one run.
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import tempfile

import numpy as np

NETWORKS = ("highway-3lane", "highway-curved", "highway-onramp", "highway-2lane", "highway-lanedrop")


def _one(job: tuple[str, int, float, str, str | None]) -> dict:
    planner, seed, duration, out, guidance = job
    from scenarios.scene_config import SceneConfig
    from scenarios.closed_loop import RunSetup, run
    from scenarios.scene import SceneWorld

    scn = SceneConfig(network=NETWORKS[seed % len(NETWORKS)], seed=seed, duration=duration)
    res = run(RunSetup(SceneWorld.of(scn), planner, guidance, progress=False), out).result
    m = res["metrics"]
    return {"planner": planner, "seed": seed, "score": m["score"], "at_fault": len(m["at_fault_collisions"]) > 0,
            "collision": len(m["collisions"]) > 0, "progress": m["weighted"]["progress"],
            "faults": res["planner_faults"], "plan_ms": res["timings_ms_per_step"]["planner_per_call"],
            "failed": [k for k, v in {**m["multipliers"], **m["weighted"]}.items() if v < 1.0 and k != "progress"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--planners", default="idm,diffusion-dit,diffusion-ssds")
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--duration", type=float, default=15.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--guidance", default=None, help="a [guidance] TOML for the diffusion planners")
    args = ap.parse_args()
    planners = args.planners.split(",")
    with tempfile.TemporaryDirectory() as out:
        jobs = [(p, s, args.duration, out, args.guidance) for p in planners for s in range(args.runs)]
        with mp.get_context("spawn").Pool(args.workers, maxtasksperchild=4) as pool:
            rows = list(pool.imap_unordered(_one, jobs))
    print(f"{args.runs} seeded {args.duration:.0f} s runs per planner on {', '.join(NETWORKS)}"
          + (f", guidance {args.guidance}" if args.guidance else ""))
    print(f"{'planner':<16} {'score':>14} {'at-fault':>9} {'any coll.':>9} {'progress':>9} {'faults':>7} {'plan ms':>8}")
    for p in planners:
        r = [x for x in rows if x["planner"] == p]
        s = 100 * np.array([x["score"] for x in r])
        ci = 1.96 * s.std(ddof=1) / np.sqrt(len(s)) if len(s) > 1 else 0.0
        print(f"{p:<16} {s.mean():7.2f} +-{ci:5.2f} {100 * np.mean([x['at_fault'] for x in r]):8.1f}% "
              f"{100 * np.mean([x['collision'] for x in r]):8.1f}% {np.mean([x['progress'] for x in r]):9.3f} "
              f"{sum(x['faults'] for x in r):7d} {np.mean([x['plan_ms'] for x in r]):8.1f}")
        fails = {}
        for x in r:
            for k in x["failed"]:
                fails[k] = fails.get(k, 0) + 1
        print(f"{'':<16} runs failing a metric: " + (", ".join(f"{k} {100 * n / len(r):.0f} %" for k, n in
                                                               sorted(fails.items())) or "none"))


if __name__ == "__main__":
    main()
