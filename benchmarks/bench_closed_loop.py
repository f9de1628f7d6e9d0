"""Closed-loop step cost against the bare SUMO step, libsumo against TraCI, observation building.

Run: python benchmarks/bench_closed_loop.py [--steps 300] [--density 7]
Prints figures measured in this one run (ratios, not absolute promises): the bridge overhead per step
(everything but SUMO's own step, the planner and the observation), the observation cost per call, and
the cost of the same loop through TraCI.
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from scenarios.closed_loop import RunSetup, drive
from scenarios.scene import SceneWorld, insert_ego, prepare_scene, start_session, write_demand
from scenarios.scene_config import SceneConfig


def bare(scene, route_file, steps: int, read: bool) -> tuple[float, float]:
    """ms per SUMO step (optionally with the one-pass state read) and the mean vehicle count."""
    session = start_session(scene, route_file)
    try:
        insert_ego(session, scene, external=False)
        counts, tic = [], time.perf_counter()
        for _ in range(steps):
            session.step()
            if read:
                counts.append(len(session.read_states()))
        ms = 1e3 * (time.perf_counter() - tic) / steps
        n = float(np.mean(counts)) if counts else float(session.api.vehicle.getIDCount())
    finally:
        session.close()
    return ms, n


def closed_loop(scene, steps: int, traci: bool) -> tuple[dict, float, float]:
    """The run set-up every run uses, an IDM ego: ms per phase, ms per step (the phases' sum), mean vehicles."""
    with tempfile.TemporaryDirectory() as tmp:
        res = drive(RunSetup(SceneWorld(scene, traci=traci), "idm", progress=False), work_dir=Path(tmp)).loop
    per_step = res.timings.per_step_ms()
    wall = sum(per_step[k] for k in ("sumo_step", "read", "observation", "planner", "bridge", "agents"))
    n = float(np.isfinite(res.log.x).sum(axis=1).mean())
    return per_step, wall, n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--density", type=float, default=7.0, help="vehicles/km/lane (7 gives about 50 on highway-3lane)")
    args = ap.parse_args()
    scene = prepare_scene(SceneConfig(duration=args.steps * 0.1, density=args.density, seed=0))
    with tempfile.TemporaryDirectory() as tmp:
        route_file = write_demand(scene, Path(tmp) / "routes.rou.xml")
        step_only, n_bare = bare(scene, route_file, args.steps, read=False)
        step_read, _ = bare(scene, route_file, args.steps, read=True)
    lib, lib_wall, n = closed_loop(scene, args.steps, traci=False)
    tra, tra_wall, _ = closed_loop(scene, args.steps, traci=True)
    overhead = lib["read"] + lib["bridge"]
    print(f"vehicles in the simulation: {n:.0f} (bare run: {n_bare:.0f}); {args.steps} steps of 0.1 s")
    print(f"bare SUMO step (libsumo)            {step_only:8.3f} ms/step")
    print(f"bare SUMO step + one-pass read      {step_read:8.3f} ms/step")
    print(f"closed loop, IDM ego (libsumo)      {lib_wall:8.3f} ms/step  = {lib_wall / step_only:5.1f}x the bare step")
    print(f"  SUMO step inside the loop         {lib['sumo_step']:8.3f} ms/step")
    print(f"  bridge overhead (read, history, tracking, push, ghost, collisions)"
          f" {overhead:6.3f} ms/step  (target <= 1.5)")
    print(f"  observation build                 {lib['observation_per_call']:8.3f} ms/call  (target <= 2)")
    print(f"  IDM planner                       {lib['planner_per_call']:8.3f} ms/call")
    print(f"closed loop, IDM ego (TraCI)        {tra_wall:8.3f} ms/step  = {tra_wall / lib_wall:5.1f}x libsumo")
    print(f"  bridge overhead over TraCI        {tra['read'] + tra['bridge']:8.3f} ms/step")


if __name__ == "__main__":
    main()
