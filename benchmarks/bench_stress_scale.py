"""Stress at scale: one 12-job stress grid on 1 worker, 2 workers and Ray (2 CPUs), and SUMO rollouts per job.

Run: python benchmarks/bench_stress_scale.py [-o runs/bench-scale] [--duration 5] [--rounds 2] [--before REF]

Each engine runs the same grid (3 stress scenes x 2 planners x 2 seeds, IDM and keep-lane egos, the
shipped DiT adversary) into its own fresh store. SUMO simulations are counted where they start: a
sitecustomize on the workers' path wraps libsumo.start and appends one line per start to a file.
With --before REF (a git commit before the batch engine ran stress scenes, e.g. d39ff99) the old
`sumo-bridge stress` suite runs one scene of the grid from a git worktree under the same counter.
Ray runs twice: with a fresh local instance per batch (`--engine ray`: the batch pays Ray's start and stop) and
on an instance already running (`ray start --head --num-cpus 2`, then `--address`), as a cluster is used; the
instance's start is timed apart. --rounds repeats every engine in alternating order and averages the walls
(this VM's timings move 10 % between runs). Prints wall times, speed-ups and rollouts per (scene, planner).
"""
from __future__ import annotations

import argparse
import os
import shutil
import sqlite3
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENES = ["lead-brake-straight", "combined-straight", "cut-in-straight"]
PLANNERS = ["idm", "keep-lane"]
SEEDS = 2

COUNTER = """
import os
if os.environ.get("SUMO_START_COUNTER"):
    try:
        import libsumo as _ls
        _start = _ls.start
        def _counted(*a, **k):
            with open(os.environ["SUMO_START_COUNTER"], "a") as fh:
                fh.write(f"{os.getpid()}\\n")
            return _start(*a, **k)
        _ls.start = _counted
    except ImportError:
        pass
"""


def _env(counter: Path, hook: Path, src: Path = ROOT) -> dict:
    env = os.environ.copy()
    env["SUMO_START_COUNTER"] = str(counter)
    env["PYTHONPATH"] = os.pathsep.join([str(hook), str(src), env.get("PYTHONPATH", "")])
    env["RAY_USAGE_STATS_ENABLED"] = "0"
    return env


def _starts(counter: Path) -> int:
    return len(counter.read_text().splitlines()) if counter.is_file() else 0


def run_engine(label: str, args: list[str], out: Path, hook: Path, tmp: Path) -> dict:
    counter = tmp / f"{label}.count"
    cmd = [sys.executable, "-m", "sumo_bridge_cli.main", "stress", "--scenarios", ",".join(SCENES),
           "--planner", ",".join(PLANNERS), "--seeds", str(SEEDS), "-o", str(out), "--quiet", *args]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, env=_env(counter, hook), capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"{label} failed ({proc.returncode}): {proc.stderr.strip().splitlines()[-1:]}")
    last = [ln for ln in proc.stdout.splitlines() if "jobs in the grid" in ln]
    conn = sqlite3.connect(out / "results.sqlite")
    try:
        keys = conn.execute("SELECT COUNT(*) FROM scenes").fetchone()[0]
    finally:
        conn.close()
    return {"label": label, "wall_s": wall, "starts": _starts(counter), "keys": keys,
            "line": last[-1] if last else ""}


def run_before(ref: str, duration: float, hook: Path, tmp: Path) -> dict | None:
    """The pre-engine suite on one scene x both planners, from a worktree of `ref`, under the same counter."""
    tree = tmp / "before"
    made = subprocess.run(["git", "worktree", "add", "--detach", str(tree), ref], cwd=ROOT, capture_output=True,
                          text=True)
    if made.returncode != 0:
        print(f"--before {ref}: no worktree ({made.stderr.strip()[:200]})")
        return None
    try:
        counter = tmp / "before.count"
        cache = tmp / "before-cache"  # a cold expert cache, as on a fresh Ray node
        env = {**_env(counter, hook, tree), "SUMO_BRIDGE_CACHE": str(cache)}
        cmd = [sys.executable, "-m", "sumo_bridge_cli.main", "stress", "--scenarios", SCENES[0], "--planner",
               ",".join(PLANNERS), "--seeds", "1", "--duration", str(duration), "--workers", "1", "-o",
               str(tmp / "before-out"), "--quiet"]
        proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
        if proc.returncode != 0:
            print(f"--before {ref}: the old suite failed: {proc.stderr.strip().splitlines()[-1:]}")
            return None
        return {"starts": _starts(counter), "jobs": len(PLANNERS)}
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT, capture_output=True)


def start_ray(env: dict) -> tuple[str, float]:
    """A running local Ray instance with 2 CPUs, as a cluster would be: its start is timed apart."""
    t0 = time.perf_counter()
    proc = subprocess.run(["ray", "start", "--head", "--num-cpus", "2", "--include-dashboard", "false",
                           "--disable-usage-stats", "--port", "6391"], env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        sys.exit(f"ray start failed: {proc.stderr.strip().splitlines()[-1:]}")
    return "127.0.0.1:6391", time.perf_counter() - t0


def stop_ray(env: dict) -> None:
    subprocess.run(["ray", "stop"], env=env, capture_output=True, text=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--out", default="runs/bench-scale")
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds per scene")
    ap.add_argument("--before", default=None, metavar="REF", help="git commit of the pre-engine suite to count")
    ap.add_argument("--rounds", type=int, default=1, help="repeat every engine, alternating their order (noise)")
    args = ap.parse_args()
    out = Path(args.out)
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    jobs = len(SCENES) * len(PLANNERS) * SEEDS
    labels = ["pool-1", "pool-2", "ray-2", "ray-2-running"]
    walls: dict[str, list[float]] = {label: [] for label in labels}
    rows: dict[str, dict] = {}
    starts_s: list[float] = []
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        hook = tmp / "hook"
        hook.mkdir()
        (hook / "sitecustomize.py").write_text(textwrap.dedent(COUNTER))
        common = ["--duration", str(args.duration)]
        extra = {"pool-1": ["--workers", "1"], "pool-2": ["--workers", "2"],
                 "ray-2": ["--workers", "2", "--engine", "ray"], "ray-2-running": ["--workers", "2", "--engine", "ray"]}
        for rnd in range(args.rounds):
            (tmp / f"{rnd}").mkdir()
            for label in (labels if rnd % 2 == 0 else labels[::-1]):
                flags = [*common, *extra[label]]
                ray_env = _env(tmp / f"{rnd}" / f"{label}.count", hook)  # the instance's workers count there
                if label == "ray-2-running":
                    address, started = start_ray(ray_env)
                    starts_s.append(started)
                    flags += ["--address", address]
                try:
                    r = run_engine(label, flags, out / f"{label}-{rnd}", hook, tmp / f"{rnd}")
                finally:
                    if label == "ray-2-running":
                        stop_ray(ray_env)
                walls[label].append(r["wall_s"])
                rows.setdefault(label, r)
                print(f"round {rnd + 1} {label:<14} {r['wall_s']:7.1f} s", flush=True)
        before = run_before(args.before, args.duration, hook, tmp) if args.before else None
    first = rows["pool-1"]
    print(f"{jobs} stress jobs ({len(SCENES)} scenes x {len(PLANNERS)} planners x {SEEDS} seeds, "
          f"{args.duration:g} s each), {first['keys']} scene keys (scenes with equal nominal set-ups share one); "
          f"{args.rounds} round(s), mean wall")
    print(f"{'engine':<14} {'wall s':>8} {'speed-up':>9} {'SUMO starts':>12} {'per job':>8}")
    mean = {label: sum(v) / len(v) for label, v in walls.items()}
    for label in labels:
        r = rows[label]
        print(f"{label:<14} {mean[label]:>8.1f} {mean['pool-1'] / mean[label]:>8.2f}x {r['starts']:>12} "
              f"{r['starts'] / jobs:>8.2f}")
    print(f"2 workers vs 1: {mean['pool-1'] / mean['pool-2']:.2f}x (target >= 1.7)")
    print(f"Ray vs pool (2 workers), a fresh local instance per batch: {mean['ray-2'] / mean['pool-2']:.2f}; "
          f"on a running instance: {mean['ray-2-running'] / mean['pool-2']:.2f} (target <= 1.10); "
          f"`ray start` itself {sum(starts_s) / len(starts_s):.1f} s, timed apart")
    if before:
        print(f"before ({args.before}, cold expert cache): {before['starts'] / before['jobs']:.2f} SUMO starts per "
              f"(scene, planner); after: {first['starts'] / jobs:.2f}")


if __name__ == "__main__":
    main()
