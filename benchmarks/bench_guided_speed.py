"""Guided sampling speed: the adversary's plan against the ego's, exact against fast, whole scenes.

Run: python benchmarks/bench_guided_speed.py [--duration 8] [--scenario combined-straight] [--repeats 1]
Prints figures measured in this one run, in one process (ratios, not absolute promises; say what else ran):
  1. scenes: simulated / wall seconds of the IDM ego No-Adv, the DiT ego No-Adv and the DiT ego + adversary
     runs (fast sampler, then the exact one: `[guidance.dps] exact = true`), and their wall-time ratios;
  2. plans, on the observations the adversary saw in the fast scene, timed back to back in this process:
     the ego's unguided 10-step DiT plan (model forward, the fast path on torch, the default fast path on ONNX
     Runtime), the adversary's guided plan (exact, fast on torch, fast with autograd energy gradients, fast with
     the analytic ones: the default), and the adversary plan / ego plan ratio;
  The scene runs come after one warm-up plan of each model, so they do not pay the one-off ONNX export.
  3. per-plan agreement of the fast adversary's final energy with the exact sampler's (same observations,
     same trigger states).
"""
from __future__ import annotations

import argparse
import contextlib
import copy
import dataclasses
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from planners.diffusion.batch import model_batch
from planners.diffusion.evaluate import plan_samples
from planners.diffusion.planner import observation_tensors, shipped_weights
from planners.diffusion.runtime import RUNTIME_ENV
from planners.guidance import planner as guided_planner
from planners.guidance.planner import GuidedDiffusionPlanner
from scenarios.closed_loop import RunSetup, run
from scenarios.scene import SceneWorld
from scenarios.stress.runner import run_scene
from scenarios.stress.spec import StressScenario, load_scenario


@contextlib.contextmanager
def on_torch():
    """The fast paths on eager torch instead of ONNX Runtime (the torch fast path), for comparison."""
    old = os.environ.get(RUNTIME_ENV)
    os.environ[RUNTIME_ENV] = "torch"
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(RUNTIME_ENV)
        else:
            os.environ[RUNTIME_ENV] = old


@contextlib.contextmanager
def on_autograd():
    """The fast sampler's energy gradients from autograd instead of planners/guidance/analytic.py (the fast
    sampler before the closed forms)."""
    from planners.guidance import dps

    analytic, step = dps.position_grad, dps.position_step
    dps.position_grad = dps.position_step = lambda *args: None
    try:
        yield
    finally:
        dps.position_grad, dps.position_step = analytic, step


def with_exact(scn: StressScenario, exact: bool) -> StressScenario:
    """The scenario with its adversary's DPS sampler exact (the reference) or fast (the default)."""
    g = copy.deepcopy(scn.guidance)
    g.setdefault("dps", {})["exact"] = exact
    return dataclasses.replace(scn, guidance=g)


def sim_over_wall(run_dir: Path) -> tuple[float, float]:
    """(simulated s, wall s) of one run directory's result.json."""
    res = json.loads((run_dir / "result.json").read_text())
    return float(res["duration_s"]), float(res["wall_time_s"])


class Recorder:
    """Keeps every observation the adversary's model is asked to sample (and the context it was reset with)."""

    def __init__(self) -> None:
        self.obs: list = []
        self.context = None
        self._sample, self._reset = GuidedDiffusionPlanner.sample, GuidedDiffusionPlanner.reset

    def __enter__(self) -> "Recorder":
        rec, sample, reset = self, self._sample, self._reset

        def recording_sample(planner, obs):
            rec.obs.append(obs)
            return sample(planner, obs)

        def recording_reset(planner, context):
            rec.context = context
            return reset(planner, context)

        GuidedDiffusionPlanner.sample, GuidedDiffusionPlanner.reset = recording_sample, recording_reset
        return self

    def __exit__(self, *exc) -> None:
        GuidedDiffusionPlanner.sample, GuidedDiffusionPlanner.reset = self._sample, self._reset


def adversary(scn: StressScenario, context, exact: bool) -> GuidedDiffusionPlanner:
    a = scn.adversary
    model = GuidedDiffusionPlanner(a.weights or shipped_weights(a.decoder), a.decoder,
                                   guidance=with_exact(scn, exact).guidance_spec())
    model.reset(context)
    return model


def time_adversary(scn, context, observations, exact: bool) -> tuple[float, list[float]]:
    """ms per guided plan over the observations in order (triggers latch as in the run), final energies."""
    model = adversary(scn, context, exact)
    energies: list[float] = []
    inner = guided_planner.guided_sample

    def measured(spec, mdl, b, scene, *args, **kw):
        x = inner(spec, mdl, b, scene, *args, **kw)
        with torch.no_grad():
            energies.append(float(spec.energy(x, scene)) if spec.energy is not None else 0.0)
        return x

    guided_planner.guided_sample = measured
    try:
        tic = time.perf_counter()
        for obs in observations:
            model.sample(obs)
        ms = 1e3 * (time.perf_counter() - tic) / len(observations)
    finally:
        guided_planner.guided_sample = inner
    return ms, energies


def time_ego(model, stats, observations, exact: bool, steps: int = 10) -> float:
    """ms per unguided 10-step DiT plan (observation tensors, batch, sampling) over the observations."""
    noise = torch.randn(1, model.cfg.agents, model.cfg.future, 4, generator=torch.Generator().manual_seed(0))
    tic = time.perf_counter()
    for obs in observations:
        raw = observation_tensors(obs, model.cfg.agents)
        with torch.no_grad():
            b = model_batch(raw, stats, model.cfg.agents)
        plan_samples(model, b, steps, 0.5, None, noise, exact=exact)
    return 1e3 * (time.perf_counter() - tic) / len(observations)


def scenes(scn: StressScenario, out: Path) -> tuple[list, dict]:
    """IDM No-Adv, then for the fast and the exact adversary: DiT No-Adv and DiT + adversary."""
    rows = []
    # one short DiT run first: the ego and the adversary share the weights, so this exports (or loads) their graphs
    run(RunSetup(SceneWorld.of(scn.with_duration(1.0).scene), "diffusion-dit", progress=False), out / "warm-up",
        name="no-adv", stamp=False)
    idm = run(RunSetup(SceneWorld.of(scn.scene), "idm", progress=False), out / "idm", name="no-adv", stamp=False)
    rows.append(("IDM ego, No-Adv", *sim_over_wall(idm.run_dir)))
    walls = {}
    with Recorder() as rec:
        run_scene(with_exact(scn, False), "diffusion-dit", out / "fast")
    for label, exact in (("fast", False), ("exact", True)):
        if exact:
            run_scene(with_exact(scn, True), "diffusion-dit", out / label)
        no = sim_over_wall(out / label / "no-adv")
        adv = sim_over_wall(out / label / "adv")
        rows.append((f"DiT ego, No-Adv ({label} run)", *no))
        rows.append((f"DiT ego + adversary ({label} sampler)", *adv))
        walls[label] = adv[1] / no[1]
    return rows, {"obs": rec.obs, "context": rec.context, "walls": walls}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="combined-straight")
    ap.add_argument("--duration", type=float, default=8.0, help="simulated seconds of each scene run")
    ap.add_argument("--repeats", type=int, default=1, help="timing passes over the recorded observations")
    ap.add_argument("--keep", type=Path, default=None, help="keep the run directories here")
    args = ap.parse_args()
    scn = load_scenario(args.scenario).with_duration(args.duration)
    print(f"{args.scenario}, {args.duration:g} s; torch threads {torch.get_num_threads()}, "
          f"load average {os.getloadavg()[0]:.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        out = args.keep or Path(tmp)
        rows, got = scenes(scn, out)
    print(f"\n{'run':44s} {'simulated s':>11s} {'wall s':>8s} {'sim/wall':>9s}")
    for label, sim, wall in rows:
        print(f"{label:44s} {sim:11.1f} {wall:8.1f} {sim / wall:9.2f}x")
    for label, r in got["walls"].items():
        print(f"wall, DiT + adversary / DiT No-Adv ({label} sampler): {r:.2f}x  (target <= 2)")
    observations, context = got["obs"], got["context"]
    if not observations:
        print("the adversary never planned: no plan timings")
        return
    ego = adversary(scn, context, exact=True)  # only for its model and statistics
    model, stats = ego.model, ego.stats
    torch.set_num_threads(1)
    t = {"ego_ref": [], "ego_torch": [], "ego_fast": [], "adv_exact": [], "adv_torch": [], "adv_autograd": [],
         "adv_fast": []}
    e_exact = e_fast = []
    for _ in range(max(1, args.repeats)):  # interleaved, so load changes hit all alike
        t["ego_ref"].append(time_ego(model, stats, observations, exact=True))
        with on_torch():
            t["ego_torch"].append(time_ego(model, stats, observations, exact=False))
        t["ego_fast"].append(time_ego(model, stats, observations, exact=False))
        ms, e_exact = time_adversary(scn, context, observations, exact=True)
        t["adv_exact"].append(ms)
        with on_torch():
            t["adv_torch"].append(time_adversary(scn, context, observations, exact=False)[0])
        with on_autograd():
            t["adv_autograd"].append(time_adversary(scn, context, observations, exact=False)[0])
        ms, e_fast = time_adversary(scn, context, observations, exact=False)
        t["adv_fast"].append(ms)
    m = {k: float(np.median(v)) for k, v in t.items()}
    print(f"\nplans over the {len(observations)} observations the adversary saw (median of {args.repeats} passes, "
          f"load average {os.getloadavg()[0]:.2f})")
    print(f"ego 10-step DiT plan, model forward (ref)   {m['ego_ref']:8.1f} ms")
    print(f"ego 10-step DiT plan, fast path on torch    {m['ego_torch']:8.1f} ms  = {m['ego_ref'] / m['ego_torch']:.2f}x faster")
    print(f"ego 10-step DiT plan, fast path (default)   {m['ego_fast']:8.1f} ms  = {m['ego_ref'] / m['ego_fast']:.2f}x faster"
          f"  (target <= 30 ms or >= 3x)")
    print(f"adversary plan, exact sampler (reference)   {m['adv_exact']:8.1f} ms  = {m['adv_exact'] / m['ego_ref']:.2f}x "
          f"the reference ego plan")
    print(f"adversary plan, fast sampler on torch       {m['adv_torch']:8.1f} ms  = {m['adv_torch'] / m['ego_torch']:.2f}x "
          f"the ego plan on torch")
    print(f"adversary plan, fast, autograd energies     {m['adv_autograd']:8.1f} ms  = {m['adv_autograd'] / m['ego_fast']:.2f}x "
          f"the default ego plan")
    print(f"adversary plan, fast sampler (default)      {m['adv_fast']:8.1f} ms  = {m['adv_fast'] / m['ego_fast']:.2f}x "
          f"the default ego plan (target <= 2)")
    ee, ef = np.asarray(e_exact), np.asarray(e_fast)
    rel = np.abs(ef - ee) / np.maximum(np.abs(ee), 1e-12)
    ok = (rel <= 0.05) | (np.abs(ef - ee) <= 0.05)
    print(f"final energy, fast vs exact: within 5 % or 0.05 in {ok.mean():.0%} of plans; median relative "
          f"difference {np.median(rel):.3f}, worst {rel.max():.3f}; mean energy {ef.mean():.3f} vs {ee.mean():.3f}")


if __name__ == "__main__":
    main()
