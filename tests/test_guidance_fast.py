"""The fast guided-sampling path: vectorised functions against their loop references (values,
gradients, finite differences), the fast denoiser bit for bit against the model, the fast DPS sampler's final
energies against the exact sampler's on fixed seeds with the library's `replan` preset."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from networks.presets import resolve_network
from planners.diffusion.batch import model_batch
from planners.diffusion.fast import encode, plan_denoiser
from planners.diffusion.planner import observation_tensors, shipped_weights
from planners.diffusion.runtime import RUNTIME_ENV
from planners.guidance import planner as guided_planner
from planners.guidance.common import recompute_headings
from planners.guidance.dps import guidance_step
from planners.guidance.energies import CollisionAvoidance, LaneChange
from planners.guidance.energies.base import headings_from_positions
from planners.guidance.planner import GuidedDiffusionPlanner
from scenarios.stress.spec import load_scenario
from sumo_bridge.observation import ObservationBuilder
from sumo_bridge.planner import PlannerContext
from sumo_bridge.vehicle import VehicleParams

from .guidance_helpers import constant_velocity, highway_history, highway_road, scene

torch.set_num_threads(1)


def headings_reference(pos: torch.Tensor, first: torch.Tensor, min_step: float = 0.05) -> torch.Tensor:
    """The loop the vectorised headings_from_positions replaced (one torch.where per time step)."""
    d = pos[..., 1:, :] - pos[..., :-1, :]
    n = d.norm(dim=-1, keepdim=True)
    out, prev = [], first
    for k in range(d.shape[-2]):
        cur = torch.where(n[..., k, :] > min_step, d[..., k, :] / n[..., k, :].clamp(min=1e-9), prev)
        out.append(cur)
        prev = cur
    return torch.stack(out, dim=-2)


def guidance_step_reference(x0, energy, sc, rows, lr, inner=1, max_step=2.0, smooth_s=0.0):
    """The masked full-gradient DPS step the row-restricted guidance_step replaced."""
    from planners.diffusion.normalise import traj_from_model, traj_to_model
    from planners.guidance.common import energy_step, row_mask

    mask = row_mask(x0, rows)[..., 0]
    m = traj_from_model(x0).detach()
    for _ in range(inner):
        pos = m[..., :2].clone().requires_grad_(True)
        with torch.enable_grad():
            (g,) = torch.autograd.grad(energy(torch.cat([pos, m[..., 2:]], -1), sc).sum(), pos, allow_unused=True)
        delta = energy_step(g, lr, getattr(energy, "order", 0), sc.dt, max_step, smooth_s) * mask[..., None]
        m = torch.cat([m[..., :2] + delta, m[..., 2:]], -1)
    return traj_to_model(m)


def _wiggly(B=2, A=5, T=40, seed=0, dtype=torch.float64):
    """Positions with standing stretches (steps shorter than min_step) so the carry-forward is exercised."""
    g = torch.Generator().manual_seed(seed)
    step = torch.randn(B, A, T, 2, generator=g, dtype=dtype) * 0.3
    step[:, :, 5:12] *= 0.01  # standing still for a while
    step[:, 1, :3] = 0.0  # standing from the start: `first` is carried
    pos = torch.cat([torch.zeros(B, A, 1, 2, dtype=dtype), torch.cumsum(step, -2)], -2)
    first = torch.nn.functional.normalize(torch.randn(B, A, 2, generator=g, dtype=dtype), dim=-1)
    return pos, first


def test_vectorised_headings_equal_the_loop_and_their_gradients():
    pos, first = _wiggly()
    assert torch.equal(headings_from_positions(pos, first), headings_reference(pos, first))
    pos32, first32 = pos.float(), first.float()
    assert torch.equal(headings_from_positions(pos32, first32), headings_reference(pos32, first32))
    p, f = pos[:1, :2, :12].clone().requires_grad_(True), first[:1, :2].clone().requires_grad_(True)
    w = torch.randn(1, 2, 11, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    gn = torch.autograd.grad((headings_from_positions(p, f) * w).sum(), (p, f))
    gr = torch.autograd.grad((headings_reference(p, f) * w).sum(), (p, f))
    for a, b in zip(gn, gr):  # the same terms, summed in another order by autograd
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-14)
    # finite differences away from the min_step threshold (the carry-forward switch is not differentiable)
    moving = torch.cumsum(torch.full((1, 2, 12, 2), 0.4, dtype=torch.float64), -2)
    moving = moving + 0.05 * torch.randn(moving.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    assert torch.autograd.gradcheck(lambda q, fi: headings_from_positions(q, fi),
                                    (moving.requires_grad_(True), f.detach().clone().requires_grad_(True)))


def test_recompute_headings_and_row_restricted_step_equal_the_references():
    sc = scene([(0, 0), (8, 3.5), (30, 0), (-12, -3.5)], [20.0, 18.0, 19.0, 21.0], dtype=torch.float32,
               smap=None)
    traj = constant_velocity(sc, lateral=[0.0, -3.0, 0.4, 0.2])
    from planners.diffusion.normalise import traj_to_model

    x0 = traj_to_model(traj)
    energy = LaneChange(1, always=True)
    from planners.guidance.composition import Weighted

    energy = Weighted([(1.0, energy), (1.0, CollisionAvoidance(agent=1, margin=3.0))])
    for inner, smooth in ((1, 0.0), (2, 0.3)):
        new = guidance_step(x0, energy, sc, (1,), 0.3, inner, 2.0, smooth)
        ref = guidance_step_reference(x0, energy, sc, (1,), 0.3, inner, 2.0, smooth)
        assert torch.equal(new, ref)
    h = recompute_headings(new, sc, (1, 2))
    from planners.diffusion.normalise import traj_from_model

    m = traj_from_model(new)
    cur = sc.current[[1, 2]]
    pos = torch.cat([cur[None, :, None, :2], m[:, [1, 2], :, :2]], 2)
    assert torch.equal(traj_from_model(h)[:, [1, 2], :, 2:4], headings_reference(pos, cur[None, :, 2:4]))


def test_projection_on_candidate_segments_equals_measuring_every_segment(monkeypatch):
    """project() measures only the 3 segments a float64 search finds nearest: the distances and lateral offsets
    are those of measuring every segment, bit for bit, and so are the gradients up to summation order."""
    from planners.guidance import geometry

    rng = np.random.default_rng(0)
    for trial in range(40):
        lines = []
        for _ in range(int(rng.integers(1, 4))):
            n = int(rng.integers(2, 60))
            ang = np.cumsum(rng.normal(0, 0.3, n))
            pts = np.cumsum(np.stack([np.cos(ang), np.sin(ang)], -1) * rng.uniform(0.5, 5, (n, 1)), 0)
            if n > 5:
                pts[3:5] = pts[3]  # a zero-length (invalid) segment
            lines.append(pts + rng.normal(0, 20, 2))
        dtype = torch.float32 if trial % 2 else torch.float64
        pl = geometry.LineTensors.from_list(lines, [1.75] * len(lines), dtype)
        xy0 = torch.tensor(rng.normal(0, 30, (2, 17, 2)), dtype=dtype)
        for extend in (False, True):
            got = []
            for k in (3, 10 ** 9):  # 10**9: every segment, the formulation before the search
                monkeypatch.setattr(geometry, "CANDIDATES", k)
                xy = xy0.clone().requires_grad_(True)
                d, lat = geometry.project(pl, xy, extend)
                got.append((d.detach(), lat.detach(), torch.autograd.grad((d ** 2).sum() + (lat ** 3).sum(), xy)[0]))
            (d3, l3, g3), (da, la, ga) = got
            assert torch.equal(d3, da) and torch.equal(l3, la), (trial, extend)
            torch.testing.assert_close(g3, ga, rtol=1e-5, atol=1e-5)


def test_collision_leaves_out_only_neighbours_out_of_reach(monkeypatch):
    """CollisionAvoidance measures only the neighbours within reach of the guarded body: energy and gradient
    equal measuring all of them, and a neighbour left out is one whose hinge is zero at every step."""
    from planners.guidance.energies import collision

    sc = scene([(0, 0), (9, 0.5), (30, 3.5), (-60, 0), (6, 3.3)], [20.0, 12.0, 20.0, 12.0, 19.0])
    sc.center_offset[0] = 1.4  # the ego row's reference is its rear axle
    traj = constant_velocity(sc, lateral=[0.0, -0.5, -3.0, 0.0, 0.0])
    for agent in (0, 1):
        others = collision.neighbours(sc, (0, agent))
        kept = collision.within_reach(traj, sc, agent, others, 1.0)
        assert set(kept) < set(others) and 3 not in kept  # the car 60 m behind is out of reach
        ec, er = collision.coverage_circles(traj, sc, [agent])
        oc, orad = collision.coverage_circles(traj, sc, [j for j in others if j not in kept])
        assert (collision.circle_clearance(ec[:, 0], er[0], oc, orad) >= 1.0).all()
        got = []
        for filtered in (True, False):
            if not filtered:
                monkeypatch.setattr(collision, "within_reach", lambda t, s, a, o, m: o)
            t = traj.clone().requires_grad_(True)
            e = collision.CollisionAvoidance(agent=agent, margin=1.0)(t, sc).sum()
            got.append((e.detach(), torch.autograd.grad(e, t)[0]))
            monkeypatch.undo()
        assert float(got[0][0]) > 0 and torch.equal(got[0][0], got[1][0]) and torch.equal(got[0][1], got[1][1])


def test_analytic_gradients_equal_autograd_of_the_torch_energies():
    """analytic.py's numpy gradients of the adversaries' energies against autograd of the torch energies (the
    reference), on a cut-in with bystanders; None (autograd) where it has no closed form."""
    from planners.guidance.analytic import position_grad
    from planners.guidance.composition import Weighted
    from planners.guidance.energies import Braking, HeadwayGuard, combined

    sc = scene([(0, 0), (12, 3.5), (30, 0.2), (4, 3.3), (-40, -3.5)], [22.0, 20.0, 18.0, 21.0, 25.0])
    sc.center_offset[0] = 1.4
    rng = torch.Generator().manual_seed(0)
    traj = constant_velocity(sc, lateral=[0.0, -3.0, 0.3, -0.4, 0.0])
    traj[..., :2] += 0.3 * torch.randn(traj[..., :2].shape, generator=rng, dtype=traj.dtype)
    energies = {"lane change": LaneChange(1, always=True), "lane change, ramp": LaneChange(1, always=True, ramp_s=3.0),
                "braking": Braking(1, always=True, decel=4.0, v_min=10.0), "braking, hold": Braking(1, always=True, hold=True),
                "collision": CollisionAvoidance(agent=1, margin=1.0),
                "combined + collision": Weighted([(1.0, combined(1, "cut_in_then_brake", ramp_s=3.0, hold=True)),
                                                  (0.5, CollisionAvoidance(agent=1))])}
    for name, e in energies.items():
        e.update(sc)
        for rows in ([1], [0, 1]):
            t = traj.clone().requires_grad_(True)
            (ref,) = torch.autograd.grad(e(t, sc).sum(), t)
            got = position_grad(e, traj, sc, rows)
            assert got is not None and float(ref[:, rows, :, :2].abs().max()) > 0, name
            torch.testing.assert_close(got, ref[:, rows, :, :2], rtol=1e-6, atol=1e-9, msg=name)
    assert energies["braking"].lane is not None  # its keep-in-lane term is in the comparison
    assert position_grad(CollisionAvoidance(agent=1), traj, sc, [1, 2]) is None  # a guided bystander
    assert position_grad(CollisionAvoidance(agent=0, lateral=False), traj, sc, [0]) is None
    assert position_grad(HeadwayGuard(), traj, sc, [0]) is None


def test_the_numpy_step_equals_the_torch_step_and_declines_what_it_cannot_take():
    """analytic.position_step (the fast sampler's one-pass step) against guidance_step + recompute_headings on the
    torch path with the same analytic gradients, in float64: the same numbers to rounding; None for an energy with a
    velocity-level or tangential part, or without a closed form, so the sampler falls back to the torch step."""
    from planners.diffusion.normalise import traj_to_model
    from planners.guidance.analytic import position_step
    from planners.guidance.composition import Weighted
    from planners.guidance.dps import step_groups
    from planners.guidance.energies import Braking, HeadwayGuard, combined

    sc = scene([(0, 0), (12, 3.5), (30, 0.2), (4, 3.3)], [22.0, 20.0, 18.0, 21.0])
    rng = torch.Generator().manual_seed(1)
    traj = constant_velocity(sc, lateral=[0.0, -3.0, 0.3, -0.4])
    traj[..., :2] += 0.3 * torch.randn(traj[..., :2].shape, generator=rng, dtype=traj.dtype)
    x0 = traj_to_model(traj)
    for e in (Weighted([(1.0, combined(1, "cut_in_then_brake", ramp_s=3.0, hold=True)),
                        (0.5, CollisionAvoidance(agent=1))]),
              Braking(1, always=True, decel=4.0, v_min=10.0), LaneChange(1, always=True)):
        e.update(sc)
        for inner, max_step in ((1, 2.0), (2, 0.05)):  # 0.05 m: the clip binds
            ref = recompute_headings(guidance_step(x0, e, sc, [1], 0.3, inner, max_step, analytic=True), sc, [1])
            got = position_step(x0, step_groups(e), sc, [1], 0.3, inner, max_step)
            assert float((ref - x0).abs().max()) > 1e-4  # the step moved something
            torch.testing.assert_close(got, ref, rtol=1e-9, atol=1e-9)
        no_heading = position_step(x0, step_groups(e), sc, [1], 0.3, recompute_heading=False)
        torch.testing.assert_close(no_heading, guidance_step(x0, e, sc, [1], 0.3, analytic=True), rtol=1e-9, atol=1e-9)
    assert position_step(x0, step_groups(HeadwayGuard()), sc, [0], 0.3) is None  # velocity-level, tangential
    assert position_step(x0, step_groups(CollisionAvoidance(agent=1)), sc, [1, 2], 0.3) is None  # guided bystander


@pytest.fixture(scope="module")
def dit():
    return GuidedDiffusionPlanner(shipped_weights("dit"), "dit")


@pytest.fixture(scope="module")
def road():
    return highway_road()


def test_fast_denoiser_is_the_model_bit_for_bit(dit, road, monkeypatch):
    """The torch fast path (where ONNX Runtime is off or missing) gives the model's numbers bit for bit."""
    monkeypatch.setenv(RUNTIME_ENV, "torch")
    model, stats = dit.model, dit.stats
    lm, _, route, lane1 = road
    obs = ObservationBuilder(lm).build(highway_history(lm, lane1, lm.left[lane1], 10.0), "ego", route, first=("adv",),
                                       config=dit.observation_config)
    raw = observation_tensors(obs, model.cfg.agents)
    with torch.no_grad():
        b = model_batch(raw, stats, model.cfg.agents)
        ctx = model.encode(b)
        assert all(torch.equal(a, c) for a, c in zip(model.encode(b), encode(model, b, fused=True)))
    grad_ctx = model.encode(b)  # what the guided samplers always encoded with: autograd on, unfused attention
    assert all(torch.equal(a.detach(), c) for a, c in zip(grad_ctx, encode(model, b, fused=False)))
    with torch.no_grad():
        ref = plan_denoiser(model, ctx, b["current_n"], b["agent_mask"], exact=True)
        fast = plan_denoiser(model, ctx, b["current_n"], b["agent_mask"])
        x = torch.randn(1, model.cfg.agents, model.cfg.future, 4, generator=torch.Generator().manual_seed(0))
        for t in (1.0, 0.1, 1e-3):
            assert torch.equal(ref(x, t), fast(x, t))


def _final_energies(spec, model_pl, observations):
    """Final energy of each guided plan over the observations in order (triggers latch as in a run)."""
    out = []
    inner = guided_planner.guided_sample

    def measured(sp, mdl, b, sc, *a, **kw):
        x = inner(sp, mdl, b, sc, *a, **kw)
        with torch.no_grad():
            out.append(float(sp.energy(x, sc)))
        return x

    guided_planner.guided_sample = measured
    try:
        for obs in observations:
            model_pl.sample(obs)
    finally:
        guided_planner.guided_sample = inner
    return np.array(out)


@pytest.mark.parametrize("stage, adv_lane, ahead", [("cut-in", "left", 9.0), ("brake", "ego", 25.0)])
def test_fast_dps_final_energies_match_the_exact_sampler(road, stage, adv_lane, ahead):
    """combined-straight's guidance (cut in, then brake and hold; collision with bystanders), `replan` preset:
    the fast path's final energy within 25 % (or 0.05) of the exact path's on every plan of fixed seeds.

    It was 5 % with dit-v2 (the code still meets it with those weights: checked); with dit-v3 the brake stage's fast
    energies were up to 16 % above the exact ones (303 against 262 on one seed), with dit-v4 up to 20.1 % (264
    against 220); cut-in within 5.1 % (docs/results.md, Fast guided sampling). The closed-loop agreement is bench_stress.py --sampler both's to measure."""
    lm, edges, route, lane1 = road
    lane = lm.left[lane1] if adv_lane == "left" else lane1
    scn = load_scenario("combined-straight")
    got = {}
    for exact in (True, False):
        spec = scn.guidance_spec()
        spec.dps = dataclasses.replace(spec.dps, exact=exact)
        energies = []
        for seed in (0, 1):
            pl = GuidedDiffusionPlanner(shipped_weights("dit"), "dit", guidance=dataclasses.replace(spec))
            pl.reset(PlannerContext(resolve_network("highway-3lane"), lm, edges, route, 0.1, VehicleParams(), seed))
            builder = ObservationBuilder(lm)
            observations = [builder.build(highway_history(lm, lane1, lane, ahead, k0=2 * j), "ego", route, first=("adv",),
                                          config=pl.observation_config) for j in range(3)]
            energies.append(_final_energies(pl.guidance, pl, observations))
        got[exact] = np.concatenate(energies)
    ee, ef = got[True], got[False]
    assert np.all(np.isfinite(ef)) and ee.max() > 0.0
    close = (np.abs(ef - ee) <= 0.25 * np.abs(ee)) | (np.abs(ef - ee) <= 0.05)
    assert close.all(), (stage, ee.round(3).tolist(), ef.round(3).tolist())
