"""Guidance on real (tiny) model samples: DPS lowers each energy, DAPSE lowers the speed-band energy,
the guided planner plans from an observation. The model is trained for 30 steps on two short SUMO runs."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from planners.data.collect import collect
from planners.data.recipe import Recipe
from planners.data.shards import load_shards
from planners.diffusion import checkpoint
from planners.diffusion.batch import model_batch, to_tensors
from planners.diffusion.train import TrainConfig, train
from planners.guidance.config import GuidanceSpec
from planners.guidance.dapse import PRESETS, DAPSEConfig, DAPSETrace
from planners.guidance.dps import DPSConfig
from planners.guidance.energies import TTC, Braking, CollisionAvoidance, DrivableArea, LaneChange, TargetSpeed, combined
from planners.guidance.geometry import scene_from_observation
from planners.guidance.planner import GuidedDiffusionPlanner
from planners.guidance.sampling import guided_sample, scene_from_raw

pytestmark = pytest.mark.slow  # SUMO scenes, diffusion sampling or training: -m 'not slow' skips them

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("guidance")
    collect(Recipe(sims=2, record_s=12.0, warmup_s=4.0, egos_per_time=3, urban_share=0.0), root / "data", workers=2,
            progress=False)
    train(root / "data", root / "model", TrainConfig(steps=30, dim=32, decoder_depth=2, batch=8, threads=1,
                                                     eval_every=30), progress=False)
    model, stats, _, _, _ = checkpoint.load(root / "model" / "checkpoint.pt")
    return root, model, stats, load_shards(root / "data")


def _scenes(tiny, n=3):
    _, model, stats, arrays = tiny
    has_nb = np.flatnonzero(arrays["agent_mask"][:, 1] & (arrays["ego_state"][:, 0] > 3.0))
    for i in has_nb[np.linspace(0, len(has_nb) - 1, n).round().astype(int)]:
        raw = to_tensors(arrays, [int(i)])
        smap = scene_from_observation(raw["lanes"][0].numpy(), raw["lane_mask"][0].numpy())
        yield raw, model_batch(raw, stats, model.cfg.agents), scene_from_raw(raw, 0, smap)


def _pair(model, b, scene, energy, sampler="dps", seed=0, **kw):
    g = torch.Generator().manual_seed(seed)
    x_T = 0.5 * torch.randn(1, model.cfg.agents, model.cfg.future, 4, generator=g)
    energy.reset()
    energy.update(scene)
    base = guided_sample(GuidanceSpec("none"), model, b, scene, g, x_T=x_T)
    x = guided_sample(GuidanceSpec(sampler, energy, kw.get("dps", DPSConfig()), kw.get("dapse", DAPSEConfig())),
                      model, b, scene, g, x_T=x_T, trace=kw.get("trace"))
    with torch.no_grad():
        return float(energy(base, scene)), float(energy(x, scene)), base, x


ENERGIES = {
    "target_speed": lambda sc: TargetSpeed(0.5 * float(sc.speed[0]) - 1, 0.5 * float(sc.speed[0]) + 1),
    "lane_change": lambda sc: LaneChange(1, always=True),
    "braking": lambda sc: Braking(1, decel=3.0, v_min=1.0, always=True),
    "drivable_area": lambda sc: DrivableArea(rows=(0, 1)),
    "ttc": lambda sc: TTC(1, lead=10),
    "collision": lambda sc: CollisionAvoidance(margin=3.0),
    "combined": lambda sc: combined(1, "cut_in_then_brake", d_comb=0.5),
}


# drivable_area is left out here: the 30-step model's vehicles barely move, so a lateral guidance step turns
# the heading recomputed from the waypoints sideways and the coverage circles with it (see the report);
# its DPS descent is tested on a curved SUMO road in test_guidance_lanes.py
@pytest.mark.parametrize("name", [n for n in ENERGIES if n != "drivable_area"])
def test_dps_lowers_each_energy(tiny, name):
    before, after = [], []
    for raw, b, scene in _scenes(tiny):
        e = ENERGIES[name](scene)
        if name == "drivable_area":  # narrow the road (strips at 60 %, no edges) so every sample violates it
            from planners.guidance.geometry import LineTensors, SceneMap
            lanes = scene.map.lanes
            scene.map = SceneMap(LineTensors(lanes.points, lanes.seg_valid, 0.6 * lanes.half_width), scene.map.ego_lane)
        e0, e1, base, x = _pair(tiny[1], b, scene, e)
        before.append(e0)
        after.append(e1)
        # only the guided rows move
        others = [r for r in range(x.shape[1]) if r not in e.rows]
        assert torch.isfinite(x).all()
        if name in ("lane_change", "braking", "ttc"):
            assert (x[0, others] - base[0, others]).abs().max() < 50.0
    assert np.mean(after) < np.mean(before) or np.mean(before) < 1e-6, (name, before, after)


def test_dapse_lowers_speed_energy_and_counts_calls(tiny):
    before, after = [], []
    # final = "langevin": a 30-step model's x0 prediction ignores its input, so a final denoise would hand
    # back the unguided sample whatever the update did; the update itself is what is tested here
    fast = DAPSEConfig(**{**PRESETS["fast"], "final": "langevin"})
    for raw, b, scene in _scenes(tiny):
        trace = DAPSETrace()
        e0, e1, _, _ = _pair(tiny[1], b, scene, ENERGIES["target_speed"](scene), "dapse", dapse=fast, trace=trace)
        before.append(e0)
        after.append(e1)
        assert trace.model_calls <= 9 and trace.unguided is not None and trace.langevin is not None
    assert np.mean(after) < np.mean(before), (before, after)


def test_guided_planner_plans_from_observation(tiny):
    from sumo_bridge.observation import Observation

    root, model, _, arrays = tiny
    i = int(np.flatnonzero(arrays["agent_mask"][:, 1])[0])
    keys = ("neighbor_agents_past", "neighbor_mask", "lanes", "lanes_speed_limit", "lanes_has_speed_limit",
            "lane_mask", "route_lanes", "route_mask", "static_objects", "static_mask", "ego_state")
    obs = Observation(**{k: arrays[k][i] for k in keys}, neighbor_ids=[], origin=np.zeros(3))
    spec = GuidanceSpec("dps", LaneChange(1, always=True), DPSConfig(steps=8))

    class Ctx:  # only what the planner reads
        seed, dt, lanemap = 0, 0.1, None
        from sumo_bridge.vehicle import VehicleParams
        vehicle = VehicleParams()

    p = GuidedDiffusionPlanner(root / "model" / "checkpoint.pt", guidance=spec, threads=1)
    p.reset(Ctx())
    traj = p.plan(obs)
    assert len(traj.t) == 81 and np.isfinite(traj.x).all() and p.neighbor_predictions.shape[0] == 10
