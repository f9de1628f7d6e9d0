"""guidance-eval's DPS goal rates with the fast sampler (the default) against the exact reference.

Run: python benchmarks/bench_guidance_eval_exact.py --data DIR [--weights W] [--scenes 40]
The same held-out scenes, seeds and weights, evaluated twice in this process: `[guidance.dps] exact` false, then
true (guidance-eval's DPS preset, `single`, otherwise unchanged). Prints, per DPS task, the goal rate of each and
their difference in points (target: within 3), the final energies and the ms per plan. DAPSE rows have no exact
variant and are left out.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from planners.diffusion.planner import shipped_weights
from planners.guidance.eval import EvalConfig, evaluate_weights, held_out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="a `sumo-bridge collect` directory (its held-out shards)")
    ap.add_argument("--weights", default=str(shipped_weights("dit")))
    ap.add_argument("--scenes", type=int, default=40)
    args = ap.parse_args()
    arrays = held_out(args.data)
    rows = {}
    for exact in (False, True):
        res = evaluate_weights(Path(args.weights), arrays, EvalConfig(scenes=args.scenes, dps_exact=exact))
        rows[exact] = {k: v for k, v in res.items() if k.endswith("/dps")}
    print(f"\n{Path(args.weights).name}, {args.scenes} held-out scenes of {args.data}")
    print(f"{'task':22s} {'n':>4s} {'met fast':>9s} {'met exact':>10s} {'diff':>7s} {'E fast':>8s} {'E exact':>8s} "
          f"{'ms fast':>8s} {'ms exact':>9s}")
    worst = 0.0
    for task, f in rows[False].items():
        e = rows[True][task]
        diff = 100 * (f["met"] - e["met"])
        worst = max(worst, abs(diff))
        print(f"{task.split('/')[0]:22s} {f['scenes']:4d} {f['met']:9.0%} {e['met']:10.0%} {diff:+6.1f}p "
              f"{f['energy_after']:8.3g} {e['energy_after']:8.3g} {f['latency_ms']:8.0f} {e['latency_ms']:9.0f}")
    print(f"largest goal-rate difference: {worst:.1f} points (target <= 3)")


if __name__ == "__main__":
    main()
