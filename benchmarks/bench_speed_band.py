"""Closed-loop DAPSE speed maintenance on nominal highways (the paper's "Guidance: DAPSE" in closed loop).

Run: python benchmarks/bench_speed_band.py [--seeds 20] [--duration 10] [--unguided-seeds 20] [-o runs/bench-band]
The shipped DiT ego with the `speed-band` preset (DAPSE, band 0.8 v0 +- 1 m/s, v0 = its speed at the first
plan) and, in the same invocation, the unguided DiT on the same seeds. Per run: the share of frames from t = 3 s
on whose speed lies in the band, and at-fault collisions. Target: >= 90 % of frames over >= 20 seeds, none at fault.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from planners.guidance.config import load_guidance
from scenarios.scene_config import SceneConfig
from scenarios.closed_loop import RunSetup, run
from scenarios.scene import SceneWorld
from sumo_bridge.runlog import RunLog

FROM_S = 3.0


def band_share(speed: np.ndarray, dt: float, factor: float, half: float) -> tuple[float, float]:
    """(share of frames from FROM_S on within factor * v0 +- half, v0); v0 = the first frame's speed."""
    v0 = float(speed[0])
    lo, hi = factor * v0 - half, factor * v0 + half
    tail = speed[int(round(FROM_S / dt)):]
    tail = tail[np.isfinite(tail)]
    return float(np.mean((tail >= lo) & (tail <= hi))) if tail.size else float("nan"), v0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--unguided-seeds", type=int, default=20)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("-o", "--out", default="runs/bench-band")
    args = ap.parse_args()
    band = load_guidance("speed-band").energy.terms[0][1]
    out = Path(args.out)
    rows = []
    for guidance, n in (("speed-band", args.seeds), (None, args.unguided_seeds)):
        for seed in range(n):
            tic = time.perf_counter()
            o = run(RunSetup(SceneWorld.of(SceneConfig(duration=args.duration, seed=seed)), "diffusion-dit", guidance,
                             progress=False), out, name=f"{guidance or 'unguided'}-s{seed}", stamp=False)
            log = RunLog.load(Path(o.run_dir) / "runlog.npz")
            share, v0 = band_share(log.speed[:, log.ego_index], log.dt, band.factor, band.half)
            m = o.result["metrics"]
            rows.append({"guidance": guidance or "none", "seed": seed, "v0": v0, "in_band": share,
                         "at_fault": len(m["at_fault_collisions"]), "score": m["score"],
                         "plan_ms": o.result["timings_ms_per_step"]["planner_per_call"]})
            r = rows[-1]
            print(f"{r['guidance']:<10} seed {seed:2d}: v0 {v0:5.1f} m/s, in band {100 * share:5.1f} % of frames "
                  f"from {FROM_S:g} s, at fault {r['at_fault']}, score {r['score']:.2f}, "
                  f"{r['plan_ms']:.0f} ms/plan ({time.perf_counter() - tic:.0f} s)", flush=True)
    print()
    for g in dict.fromkeys(r["guidance"] for r in rows):
        rs = [r for r in rows if r["guidance"] == g]
        share = np.array([r["in_band"] for r in rs])
        print(f"{g:<10} {len(rs)} seeds: frames in band {100 * np.nanmean(share):.1f} % (min over runs "
              f"{100 * np.nanmin(share):.0f} %), runs >= 90 %: {int(np.sum(share >= 0.9))}/{len(rs)}, at-fault "
              f"collisions {sum(r['at_fault'] for r in rs)}, score {np.mean([r['score'] for r in rs]):.3f}, "
              f"{np.mean([r['plan_ms'] for r in rs]):.0f} ms/plan")
    (out / "bench_speed_band.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
