"""`sumo-bridge guidance-eval`: how well each energy steers samples on held-out SUMO scenes.

Held-out scenes are the validation shards of a data directory (whole simulations the model never saw).
Per scene one initial noise is drawn and shared by every sampler, so "deviation from unguided" measures
the guidance, not the sampling noise. Tasks and goals:
- target_speed (ego; none / DPS / DAPSE fast, paper and default presets): band [f v0 - h, f v0 + h]; met if every speed over 0.5 s after
  settle_s lies inside the band;
- lane_change (adversary = nearest neighbour 2-6 m beside the ego lane within 30 m; DPS, ramp_s 3 as the
  scenario library): met if it comes within 0.5 m of the ego lane centreline within the horizon;
- braking (lead in the ego lane within 60 m; DPS): met if its acceleration (0.5 s differences) follows the
  profile within 0.5 m/s^2 RMS;
- drivable_area (ego and neighbours within 40 m; DPS): met if no coverage circle within 70 m of the ego
  (the observation's lane coverage) sticks off the road by more than 0.1 m;
- ttc (nearest neighbour, lead 1 s; DPS) and collision (ego; DAPSE): energy and clearance, no goal.
Reported per (task, sampler): scenes, goal-met rate, energy before/after, deviation from unguided on the
guided rows (m), jerk (mean |d3p/dt3| at 0.1 s, m/s^3, unguided beside), latency per plan (ms).
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from networks.errors import UserError
from networks.files import write_text_atomic
from planners.data.shards import load_shards, read_manifest
from planners.diffusion import checkpoint
from planners.diffusion.batch import model_batch, to_tensors
from planners.diffusion.normalise import traj_from_model
from planners.diffusion.planner import shipped_weights
from planners.diffusion.train import split_shards

from .config import GuidanceSpec
from .dapse import PRESETS, DAPSEConfig, DAPSETrace
from .dps import PRESETS as DPS_PRESETS
from .dps import DPSConfig
from .energies import TTC, Braking, CollisionAvoidance, DrivableArea, LaneChange, TargetSpeed
from .energies.base import GuidanceScene, with_current
from .energies.collision import circle_clearance
from .energies.base import coverage_circles
from .energies.lane_change import lateral_deviation
from .geometry import scene_from_observation
from .sampling import guided_sample, scene_from_raw

DT = 0.1


@dataclass
class EvalConfig:
    scenes: int = 40
    seed: int = 0
    speed_factor: float = 0.8
    band_half: float = 1.0
    settle_s: float = 2.0
    aim_margin: float = 0.4  # m/s: the speed energy's band sits this far inside the goal's
    min_speed: float = 5.0
    dps_preset: str = "single"  # one open-loop sample must meet the goal (planners/guidance/dps.py)
    dps_exact: bool = False  # the DPS rows with the exact reference sampler (benchmarks/bench_guidance_eval_exact.py)
    lane_change_ramp_s: float = 3.0  # as the scenario library: a cut-in over ~3 s, not a jump at 0.1 s
    brake_decel: float = 3.0
    brake_v_min: float = 2.0


def default_weights() -> list[Path]:
    paths = [shipped_weights("dit"), shipped_weights("ssds")]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise UserError(f"shipped weights not found ({', '.join(missing)}): train them or pass --weights FILE")
    return paths


def held_out(data_dir: str | Path) -> dict[str, np.ndarray]:
    manifest = read_manifest(data_dir)
    _, val = split_shards(manifest, 0.1)
    return load_shards(data_dir, val)


def jerk(pos: np.ndarray) -> float:
    """Mean |third difference| / dt^3 of positions [..., T+1, 2]."""
    j = np.diff(pos, n=3, axis=-2) / DT ** 3
    return float(np.linalg.norm(j, axis=-1).mean())


def _pos(x: torch.Tensor, scene: GuidanceScene, rows) -> np.ndarray:
    return with_current(x, scene, rows).double().numpy()


def _candidates(scene: GuidanceScene) -> dict[str, int | None]:
    """Rows for the adversarial tasks: adjacent-lane neighbour, lead in the ego lane, nearest neighbour."""
    out = {"lane_change": None, "braking": None, "nearest": None}
    lane = scene.map.ego_lane
    valid = [int(i) for i in torch.nonzero(scene.agent_mask).flatten() if int(i) > 0]
    if not valid:
        return out
    cur = scene.current.double()
    with torch.no_grad():
        lat = lateral_deviation(cur[:, :2].float(), lane).double()
    dist = cur[:, :2].norm(dim=-1)
    out["nearest"] = min(valid, key=lambda i: float(dist[i]))
    adj = [i for i in valid if 2.0 <= abs(float(lat[i])) <= 6.0 and abs(float(cur[i, 0])) <= 30.0]
    if adj:
        out["lane_change"] = min(adj, key=lambda i: float(dist[i]))
    lead = [i for i in valid if abs(float(lat[i])) < 1.5 and 0.0 < float(cur[i, 0]) <= 60.0]
    if lead:
        out["braking"] = min(lead, key=lambda i: float(cur[i, 0]))
    return out


def _braking_met(pos: np.ndarray, h: np.ndarray, energy: Braking) -> bool:
    s = (pos[1:] - pos[0]) @ h
    s = np.concatenate([[0.0], s])[::5]  # every 0.5 s
    v = np.diff(s) / 0.5
    a = np.diff(v) / 0.5
    vstar, _ = energy.profile(len(pos) - 1, DT)
    v_ref = np.concatenate([[energy.v_star], vstar.numpy()])[::5]
    a_ref = np.diff(np.diff(np.concatenate([[0.0], np.cumsum(v_ref[1:] * 0.5)])) / 0.5) / 0.5
    n = min(len(a), len(a_ref))
    return bool(np.sqrt(np.mean((a[:n] - a_ref[:n]) ** 2)) <= 0.5)


def evaluate_weights(path: Path, arrays: dict, cfg: EvalConfig, progress: bool = True,
                     figure: Path | None = None) -> dict:
    model, stats, _, _, _ = checkpoint.load(path)
    agents = model.cfg.agents
    n = len(arrays["future"])
    idx = np.linspace(0, n - 1, min(cfg.scenes, n)).round().astype(int)
    rows: dict[tuple[str, str], dict[str, list]] = {}
    fast = replace(DAPSEConfig(**PRESETS["fast"]), beta=1.0)
    paper, default = DAPSEConfig(**PRESETS["paper"]), DAPSEConfig(**PRESETS["default"])  # evaluated beside fast
    dps = replace(DPSConfig(**DPS_PRESETS[cfg.dps_preset]), exact=cfg.dps_exact)
    fig_done = figure is None

    def record(task, sampler, **vals):
        d = rows.setdefault((task, sampler), {})
        for k, v in vals.items():
            d.setdefault(k, []).append(v)

    for k, i in enumerate(tqdm(idx, desc=f"guidance-eval {path.name}", unit="scene", disable=not progress)):
        raw = to_tensors(arrays, [int(i)])
        try:
            smap = scene_from_observation(raw["lanes"][0].numpy(), raw["lane_mask"][0].numpy())
        except ValueError:
            continue
        scene = scene_from_raw(raw, 0, smap)
        b = model_batch(raw, stats, agents)
        g = torch.Generator().manual_seed(cfg.seed * 100003 + int(i))
        x_T = 0.5 * torch.randn(1, agents, model.cfg.future, 4, generator=g)
        tic = time.perf_counter()
        base = guided_sample(GuidanceSpec("none"), model, b, scene, g, x_T=x_T)
        lat_none = 1e3 * (time.perf_counter() - tic)
        cand = _candidates(scene)

        def run(task, sampler, energy, goal, dapse_cfg=fast, trace=None, metric=None):
            energy.reset()
            energy.update(scene)
            spec = GuidanceSpec(sampler.split("-")[0], energy, dps, dapse_cfg)
            tic = time.perf_counter()
            x = guided_sample(spec, model, b, scene, torch.Generator().manual_seed(int(i)), x_T=x_T, trace=trace)
            ms = 1e3 * (time.perf_counter() - tic)
            r = list(energy.rows)
            with torch.no_grad():
                e0, e1 = float(energy(base, scene)), float(energy(x, scene))
            pb, pg = _pos(base, scene, r), _pos(x, scene, r)
            record(task, sampler, energy_before=e0, energy_after=e1, met=goal(x), met_unguided=goal(base),
                   deviation=float(np.linalg.norm(pg - pb, axis=-1).mean()), jerk=jerk(pg), jerk_unguided=jerk(pb),
                   latency_ms=ms, latency_unguided_ms=lat_none, **({} if metric is None else metric(x)))
            return x

        v0 = float(scene.speed[0])
        if v0 >= cfg.min_speed:
            lo, hi = cfg.speed_factor * v0 - cfg.band_half, cfg.speed_factor * v0 + cfg.band_half
            start = int(round(cfg.settle_s / DT))

            def speed_goal(x, lo=lo, hi=hi):
                # speeds over 0.5 s (as the braking goal and the realism metric): 0.1 s differences of a
                # sample's waypoints carry centimetre jitter worth +-0.5 m/s, which no band of +-1 m/s survives
                p = with_current(x, scene, [0])[0, 0].numpy()
                v = np.linalg.norm(np.diff(p[::5], axis=0), axis=-1) / (5 * DT)
                return bool(((v[start // 5:] >= lo) & (v[start // 5:] <= hi)).all())

            # the energy aims inside the band by `aim_margin`: DPS lands speeds on the band edge it steps
            # towards, where half of them fall a hair outside the goal's band
            m = min(cfg.aim_margin, 0.5 * (hi - lo))
            mk = lambda: TargetSpeed(lo + m, hi - m, (0,), cfg.settle_s)
            for sampler, dcfg in (("dps", fast), ("dapse", fast), ("dapse-paper", paper), ("dapse-default", default)):
                trace = DAPSETrace() if sampler == "dapse" and not fig_done else None
                run("target_speed", sampler, mk(), speed_goal, dapse_cfg=dcfg, trace=trace)
                if trace is not None:
                    _figure(figure, trace, scene, (lo, hi))
                    fig_done = True
            record("target_speed", "none", met=speed_goal(base), latency_ms=lat_none, jerk=jerk(_pos(base, scene, [0])))
        a = cand["lane_change"]
        if a is not None:
            def lc_goal(x, a=a):
                d = lateral_deviation(x[0, a, :, :2], smap.ego_lane).abs()
                return bool(d.min() <= 0.5)
            run("lane_change", "dps", LaneChange(a, always=True, ramp_s=cfg.lane_change_ramp_s), lc_goal)
        a = cand["braking"]
        if a is not None and float(scene.speed[a]) > cfg.brake_v_min + 1.0:
            e = Braking(a, decel=cfg.brake_decel, v_min=cfg.brake_v_min, always=True)
            h = scene.current[a, 2:4].double().numpy()
            run("braking", "dps", e, lambda x, a=a, e=e, h=h: _braking_met(_pos(x, scene, [a])[0, 0], h, e))
        near = [r for r in range(agents) if bool(scene.agent_mask[r]) and float(scene.current[r, :2].norm()) <= 40.0]

        def da_goal(x, near=near):  # circles within the observation's lane coverage (70 m)
            c, rad = coverage_circles(x, scene, near)
            pen = torch.relu(rad[None, :, None, None] - smap.signed_distance(c))
            return bool((pen[c.norm(dim=-1) <= 70.0] <= 0.1).all())
        run("drivable_area", "dps", DrivableArea(tuple(near), range_m=70.0), da_goal)
        a = cand["nearest"]
        if a is not None:
            def gap(x, a=a):
                p = with_current(x, scene, [0, a])[0]
                return {"min_gap_m": float((p[0] - p[1]).norm(dim=-1).min())}
            run("ttc", "dps", TTC(a, lead=10), lambda x: False, metric=gap)

            def clearance(x):
                others = [r for r in range(1, agents) if bool(scene.agent_mask[r])]
                ec, er = coverage_circles(x, scene, [0])
                oc, orr = coverage_circles(x, scene, others)
                return float(circle_clearance(ec[:, 0], er[0], oc, orr).min())
            run("collision", "dapse", CollisionAvoidance(), lambda x: clearance(x) > 0.0,
                metric=lambda x: {"min_clearance_m": clearance(x)})
    return summarise(rows)


def summarise(rows: dict) -> dict:
    out = {}
    for (task, sampler), d in sorted(rows.items()):
        s = {"scenes": len(d["met"])}
        for k, v in d.items():
            s[k] = float(np.mean(v)) if len(v) else None
        s["met"] = s.pop("met")
        out[f"{task}/{sampler}"] = s
    return out


def _figure(path: Path, trace: DAPSETrace, scene: GuidanceScene, band) -> None:
    """The paper's DAPSE figure: unguided sample, after the Langevin update, final (ego in colour)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(12, 8), sharex=True, sharey=True)
    lanes = scene.map.lanes.points.numpy()
    titles = ("unguided sample (reverse ODE)", "after the first Langevin energy update", "final sample (last level)")
    for ax, x, title in zip(axes, (trace.unguided, trace.langevin, trace.final), titles):
        m = traj_from_model(x)[0].numpy()
        for l in lanes:
            ax.plot(l[:, 0], l[:, 1], color="0.85", lw=6, solid_capstyle="butt", zorder=0)
        for r in range(1, m.shape[0]):
            if bool(scene.agent_mask[r]):
                ax.plot(m[r, :, 0], m[r, :, 1], color="0.5", lw=1)
        pos = np.concatenate([[[0.0, 0.0]], m[0, :, :2]])
        v = np.linalg.norm(np.diff(pos, axis=0), axis=1) / DT
        sc = ax.scatter(pos[1:, 0], pos[1:, 1], c=v, cmap="viridis", s=8, vmin=0, vmax=max(band[1] * 1.6, 1))
        ax.set_title(f"{title}\nego end x = {pos[-1, 0]:.0f} m, mean v = {v.mean():.1f} m/s")
        ax.set_ylim(-12, 12)
        ax.set_xlim(-20, max(60.0, float(pos[:, 0].max()) + 20))
        ax.set_ylabel("y (m)")
    axes[-1].set_xlabel("x (m, ego frame; y stretched)")
    fig.colorbar(sc, ax=axes, label=f"ego speed (m/s); band {band[0]:.1f}-{band[1]:.1f}")
    fig.suptitle("Speed maintenance with DAPSE")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_eval(data_dir: str | Path, weights: list[Path] | None, out: str | Path, scenes: int = 40,
             progress: bool = True, seed: int = 0) -> dict:
    weights = default_weights() if not weights else [Path(w) for w in weights]
    for w in weights:
        if not w.is_file():
            raise UserError(f"weights {w} do not exist")
    if data_dir is None:
        raise UserError("guidance-eval needs --data DIR (a directory made by `sumo-bridge collect`)")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    arrays = held_out(data_dir)
    cfg = EvalConfig(scenes=scenes, seed=seed)
    result = {"data": str(data_dir), "config": cfg.__dict__, "models": {}}
    for k, w in enumerate(weights):
        fig = out / f"dapse_speed_{w.stem}.png"
        torch.manual_seed(seed)
        result["models"][str(w)] = evaluate_weights(w, arrays, cfg, progress, fig)
    write_text_atomic(out / "guidance_eval.json", json.dumps(result, indent=2))
    return result


def format_table(result: dict) -> str:
    lines = []
    for w, tasks in result["models"].items():
        lines.append(f"== {w}")
        lines.append(f"{'task/sampler':26s} {'n':>4s} {'met':>6s} {'met0':>6s} {'E before':>9s} {'E after':>9s} "
                     f"{'dev m':>6s} {'jerk':>7s} {'jerk0':>7s} {'ms':>7s}")
        for name, s in tasks.items():
            f = lambda k, fmt="{:.3g}": ("-" if s.get(k) is None else fmt.format(s[k]))
            lines.append(f"{name:26s} {s['scenes']:4d} {f('met', '{:.0%}'):>6s} {f('met_unguided', '{:.0%}'):>6s} "
                         f"{f('energy_before'):>9s} {f('energy_after'):>9s} {f('deviation', '{:.2f}'):>6s} "
                         f"{f('jerk', '{:.1f}'):>7s} {f('jerk_unguided', '{:.1f}'):>7s} {f('latency_ms', '{:.0f}'):>7s}")
    return "\n".join(lines)
