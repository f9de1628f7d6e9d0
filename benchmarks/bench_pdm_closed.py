"""Plan latency of pdm-closed (15 proposals simulated and scored per plan) beside idm and cruise, in closed loop.

Run: python benchmarks/bench_pdm_closed.py [--scenes highway-3lane,highway-curved,...] [--seeds 2] [--duration 10]
Each planner drives each scene (a nominal run: `sumo-bridge run`'s scene) for `--duration` s per seed; every
plan() call is timed in process (the planner's own thread, as the guard runs it) and the table gives mean,
median, 95th percentile and maximum per plan, and the run's score. The ego replans every 0.1 s step, so a plan
must stay well under 100 ms (the guard's budget, sumo_bridge/guard.py, is --plan-timeout, 30 s by default).
The stress table beside idm: python benchmarks/bench_stress.py --planners idm,pdm-closed,cruise.
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from planners.cruise import CruisePlanner
from planners.idm import IDMPlanner
from planners.pdm_closed import PDMClosedPlanner
from scenarios.closed_loop import RunSetup, run
from scenarios.scene import SceneWorld
from scenarios.scene_config import SceneConfig

TIMES: list[float] = []


def timed(base: type) -> type:
    class Timed(base):
        def plan(self, obs):
            t0 = time.perf_counter()
            out = super().plan(obs)
            TIMES.append(time.perf_counter() - t0)
            return out

    Timed.__name__ = f"Timed{base.__name__}"
    return Timed


TimedIDMPlanner, TimedPDMClosedPlanner, TimedCruisePlanner = map(timed, (IDMPlanner, PDMClosedPlanner, CruisePlanner))
PLANNERS = {"idm": "TimedIDMPlanner", "pdm-closed": "TimedPDMClosedPlanner", "cruise": "TimedCruisePlanner"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default="highway-3lane,highway-curved,urban-grid,nuplan-intersection")
    ap.add_argument("--planners", default="idm,pdm-closed,cruise")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--duration", type=float, default=10.0)
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as out:
        for network in args.scenes.split(","):
            for planner in args.planners.split(","):
                TIMES.clear()
                scores = []
                for seed in range(args.seeds):
                    setup = RunSetup(SceneWorld.of(SceneConfig(network=network, seed=seed, duration=args.duration)),
                                     f"__main__:{PLANNERS[planner]}", progress=False)
                    scores.append(run(setup, Path(out) / planner).result["metrics"]["score"])
                ms = np.asarray(TIMES) * 1e3
                rows.append((network, planner, len(ms), ms.mean(), np.median(ms), np.percentile(ms, 95), ms.max(),
                             100.0 * np.mean(scores)))
                print(f"{network:20s} {planner:11s} plans {len(ms):4d}  mean {ms.mean():6.1f}  p50 {np.median(ms):6.1f}"
                      f"  p95 {np.percentile(ms, 95):6.1f}  max {ms.max():6.1f} ms   score {100 * np.mean(scores):6.2f}",
                      flush=True)
    for planner in args.planners.split(","):
        ms = [r for r in rows if r[1] == planner]
        n = sum(r[2] for r in ms)
        print(f"all scenes  {planner:11s} plans {n:5d}  mean {sum(r[2] * r[3] for r in ms) / n:6.1f} ms  "
              f"worst p95 {max(r[5] for r in ms):6.1f} ms  worst max {max(r[6] for r in ms):6.1f} ms")


if __name__ == "__main__":
    main()
