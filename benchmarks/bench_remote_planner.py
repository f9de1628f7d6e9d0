"""What a planner in another process costs: the same IDM plan on localhost (remote://) against in process.

Run: python benchmarks/bench_remote_planner.py [--steps 200] [--rounds 5]
A closed-loop IDM run records its context and every observation; each is then planned again by IDM in this
process and by IDM behind examples/remote_planner/serve.py on 127.0.0.1, both through the PlannerGuard as a
run calls them, in alternating rounds. Prints the median ms per plan of each, their difference (what the wire
adds: MessagePack, two socket hops, the arrays both ways; target <= 1 ms) and their ratio, measured in this one
run, and checks the two answers are the same plan.
"""
from __future__ import annotations

import argparse
import copy
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from planners.idm import IDMPlanner  # noqa: E402
from planners.remote.client import RemotePlanner  # noqa: E402
from scenarios.closed_loop import RunSetup, drive  # noqa: E402
from scenarios.scene import SceneWorld  # noqa: E402
from scenarios.scene_config import SceneConfig  # noqa: E402
from sumo_bridge.guard import GuardedPlanner  # noqa: E402


class Recorder(IDMPlanner):
    """IDM that keeps its run's context and every observation it was asked to plan from."""

    def reset(self, context):
        super().reset(context)
        self.context, self.observations = context, []

    def plan(self, obs):
        self.observations.append(copy.deepcopy(obs))
        return super().plan(obs)


def record(steps: int, density: float):
    recorder = Recorder()
    world = SceneWorld.of(SceneConfig(duration=steps * 0.1, density=density, seed=0))
    with tempfile.TemporaryDirectory() as tmp:
        drive(RunSetup(world, "idm", progress=False), work_dir=Path(tmp), agent=GuardedPlanner(recorder))
    return recorder.context, recorder.observations


def start_server() -> tuple[subprocess.Popen, int]:
    proc = subprocess.Popen([sys.executable, str(ROOT / "examples" / "remote_planner" / "serve.py"), "--port", "0",
                             "--planner", "idm"], stdout=subprocess.PIPE, text=True)
    line: list[str] = []
    reader = threading.Thread(target=lambda: line.append(proc.stdout.readline()), daemon=True)
    reader.start()
    reader.join(60.0)
    if not line or not line[0].startswith("listening on "):
        proc.kill()
        raise SystemExit("the planner server did not start")
    return proc, int(line[0].rsplit(":", 1)[1])


def per_plan_ms(planner: GuardedPlanner, observations) -> tuple[np.ndarray, list]:
    out, plans = [], []
    for obs in observations:
        tic = time.perf_counter()
        plans.append(planner.plan(obs))
        out.append(time.perf_counter() - tic)
    return 1e3 * np.array(out), plans


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200, help="closed-loop steps recorded (one plan each)")
    ap.add_argument("--rounds", type=int, default=5, help="alternating rounds over every recorded observation")
    ap.add_argument("--density", type=float, default=18.0, help="background vehicles per km per lane")
    args = ap.parse_args()
    context, observations = record(args.steps, args.density)
    proc, port = start_server()
    try:
        local, remote = GuardedPlanner(IDMPlanner()), GuardedPlanner(RemotePlanner("127.0.0.1", port))
        local.reset(context)
        remote.reset(context)
        assert not remote.reset_events, remote.reset_events
        per_plan_ms(local, observations[:20]), per_plan_ms(remote, observations[:20])  # warm both
        times = {"local": [], "remote": []}
        for _ in range(args.rounds):
            ms, local_plans = per_plan_ms(local, observations)
            times["local"].append(ms)
            ms, remote_plans = per_plan_ms(remote, observations)
            times["remote"].append(ms)
        same = all(np.array_equal(a.x, b.x) and np.array_equal(a.y, b.y) and np.array_equal(a.heading, b.heading)
                   for a, b in zip(local_plans, remote_plans))
        local.close()
        remote.close()
    finally:
        proc.kill()
        proc.wait()
    lo, re_ = np.median(np.concatenate(times["local"])), np.median(np.concatenate(times["remote"]))
    obs = observations[0]
    size = sum(getattr(obs, k).nbytes for k in ("neighbor_agents_past", "lanes", "route_lanes", "static_objects"))
    print(f"{len(observations)} recorded observations x {args.rounds} rounds, IDM ego, {int(obs.neighbor_mask.sum())} "
          f"neighbours at the first, ~{size / 1024:.0f} KiB of arrays per plan")
    print(f"in process (guarded)          {lo:7.3f} ms/plan (median)")
    print(f"remote on 127.0.0.1 (guarded) {re_:7.3f} ms/plan (median)")
    print(f"difference                    {re_ - lo:7.3f} ms/plan  (target <= 1.0)")
    print(f"ratio                         {re_ / lo:7.2f}x")
    print(f"same plans                    {same}")


if __name__ == "__main__":
    main()
