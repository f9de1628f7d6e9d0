"""The ONNX Runtime fast path (planners/diffusion/runtime.py) against the torch model it was exported from:
the same numbers to float rounding, the disk cache reused, and torch where it cannot run."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from planners.diffusion import runtime
from planners.diffusion.batch import model_batch
from planners.diffusion.evaluate import plan_samples
from planners.diffusion.fast import PlanDenoiser, encode, plan_denoiser
from planners.diffusion.planner import DiffusionPlanner, observation_tensors
from sumo_bridge.observation import ObservationBuilder

from .guidance_helpers import highway_history, highway_road

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def dit():
    return DiffusionPlanner(decoder="dit")


@pytest.fixture(scope="module")
def ssds():
    return DiffusionPlanner(decoder="ssds")


@pytest.fixture(scope="module")
def road():
    return highway_road()


def _batch(planner, road, ahead: float = 10.0):
    """The model batch of an observation on the highway preset: the adversary `ahead` m ahead on the left."""
    lm, _, route, lane1 = road
    obs = ObservationBuilder(lm).build(highway_history(lm, lane1, lm.left[lane1], ahead), "ego", route,
                                       first=("adv",), config=planner.observation_config)
    with torch.no_grad():
        return model_batch(observation_tensors(obs, planner.model.cfg.agents), planner.stats, planner.model.cfg.agents)


@pytest.mark.parametrize("decoder", ["dit", "ssds"])
def test_onnx_runtime_gives_the_model_numbers_to_float_rounding(decoder, road, monkeypatch, request):
    monkeypatch.delenv(runtime.RUNTIME_ENV, raising=False)
    planner = request.getfixturevalue(decoder)
    model = planner.model
    b = _batch(planner, road)
    assert runtime.enabled(model)
    with torch.no_grad():
        ref_ctx = model.encode(b)
        ctx = encode(model, b)
        for a, c in zip(ref_ctx, ctx):
            np.testing.assert_allclose(c.float().numpy(), a.float().numpy(), rtol=1e-4, atol=1e-4)
        ref = plan_denoiser(model, ref_ctx, b["current_n"], b["agent_mask"], exact=True)
        fast = plan_denoiser(model, ref_ctx, b["current_n"], b["agent_mask"])
        assert isinstance(fast, runtime.Denoiser)
        assert not model.training  # the export left the model in eval mode
        x = torch.randn(1, model.cfg.agents, model.cfg.future, 4, generator=torch.Generator().manual_seed(0))
        for t in (1.0, 0.1, 1e-3):
            np.testing.assert_allclose(fast(x, t).numpy(), ref(x, t).numpy(), rtol=1e-4, atol=1e-4)
    noise = torch.randn(1, model.cfg.agents, model.cfg.future, 4, generator=torch.Generator().manual_seed(1))
    plan_ref = plan_samples(model, b, 10, 0.5, None, noise, exact=True)
    plan_fast = plan_samples(model, b, 10, 0.5, None, noise)
    assert float((plan_fast - plan_ref).abs().max()) < 5e-3  # metres, after 10 solver steps


def _fresh_cache(monkeypatch, path) -> None:
    """An empty disk cache and no sessions in this process: the next use exports."""
    monkeypatch.setenv("SUMO_BRIDGE_CACHE", str(path))
    monkeypatch.setattr(runtime, "_sessions", {})


def _encode_into_fresh_cache(dit, road, ahead, monkeypatch, path):
    """(model, batch, its ONNX Runtime encoding, the exported encoder files) with an empty cache at `path`."""
    b = _batch(dit, road, ahead)
    _fresh_cache(monkeypatch, path)
    with torch.no_grad():
        ctx = encode(dit.model, b)
    return dit.model, b, ctx, list(runtime.cache_dir().glob("encoder-*.onnx"))


def test_the_exported_graph_is_cached_on_disk_and_reused(dit, road, monkeypatch, tmp_path):
    model, b, first, files = _encode_into_fresh_cache(dit, road, 12.0, monkeypatch, tmp_path)
    assert len(files) == 1
    monkeypatch.setattr(runtime, "_sessions", {})  # a new process: only the disk cache is left

    def no_export(*a, **kw):
        raise AssertionError("exported again although the cache holds the graph")

    monkeypatch.setattr(torch.onnx, "export", no_export)
    with torch.no_grad():
        again = encode(model, b)
    assert all(torch.equal(x, y) for x, y in zip(first, again))


def test_a_broken_cache_file_is_exported_again(dit, road, monkeypatch, tmp_path):
    model, b, ok, files = _encode_into_fresh_cache(dit, road, 14.0, monkeypatch, tmp_path)
    assert files
    for f in files:
        f.write_bytes(f.read_bytes()[:100])  # truncated
    monkeypatch.setattr(runtime, "_sessions", {})
    with torch.no_grad():
        again = encode(model, b)
    assert all(torch.equal(x, y) for x, y in zip(ok, again))
    assert (model.checkpoint_digest, "encoder") not in runtime._failed


def test_torch_runs_where_onnx_runtime_cannot(dit, road, monkeypatch, tmp_path):
    model = dit.model
    b = _batch(dit, road, 16.0)
    with torch.no_grad():
        ctx = model.encode(b)
    # switched off by the environment
    monkeypatch.setenv(runtime.RUNTIME_ENV, "torch")
    assert not runtime.enabled(model)
    assert isinstance(plan_denoiser(model, ctx, b["current_n"], b["agent_mask"]), PlanDenoiser)
    monkeypatch.delenv(runtime.RUNTIME_ENV)
    # a model that was not loaded from a checkpoint (in training: its weights change)
    fresh = type(model)(model.cfg).eval()
    assert not runtime.enabled(fresh)
    # an export that fails: one warning, then the torch path with the model's own numbers
    _fresh_cache(monkeypatch, tmp_path)
    monkeypatch.setattr(runtime, "_failed", set())

    def broken(*a, **kw):
        raise RuntimeError("an operator this exporter does not know")

    monkeypatch.setattr(torch.onnx, "export", broken)
    with pytest.warns(RuntimeWarning, match="denoiser runs on eager torch"):
        den = plan_denoiser(model, ctx, b["current_n"], b["agent_mask"])
    assert isinstance(den, PlanDenoiser)
    with torch.no_grad(), pytest.warns(RuntimeWarning, match="encoder runs on eager torch"):
        assert all(torch.equal(x, y) for x, y in zip(encode(model, b), model.encode(b)))

