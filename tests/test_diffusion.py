"""The diffusion model: shapes and masks, the solver on analytic Gaussians, training, checkpoints, bad input."""
from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
import torch

from planners.diffusion import checkpoint, sde
from planners.diffusion.batch import model_batch, to_tensors
from planners.diffusion.encoder import ModelConfig
from planners.diffusion.evaluate import x0_loss
from planners.diffusion.model import DiffusionModel
from planners.diffusion.normalise import compute_stats, traj_to_model
from planners.diffusion.solver import sample, time_steps
from planners.diffusion.train import TrainConfig, train
from tests.test_collect import TINY, tiny_data  # noqa: F401  (module fixture reused)
from planners.data.shards import load_shards

pytestmark = pytest.mark.slow  # SUMO scenes, diffusion sampling or training: -m 'not slow' skips them

SMALL = dict(dim=32, heads=2, mixer_depth=1, fusion_depth=1, decoder_depth=2, ssds_dual=1)


def _batch(data_dir, n=8):
    arrays = load_shards(data_dir)
    raw = to_tensors(arrays, np.arange(min(n, len(arrays["future"]))))
    return arrays, raw, compute_stats(to_tensors(arrays))


@pytest.mark.parametrize("decoder", ["dit", "ssds"])
def test_shapes_and_masks(tiny_data, decoder):
    torch.manual_seed(0)
    _, raw, stats = _batch(tiny_data)
    model = DiffusionModel(ModelConfig(decoder=decoder, **SMALL))
    for p in model.parameters():  # leave adaLN-Zero's zero init, so outputs depend on inputs
        torch.nn.init.normal_(p, std=0.05)
    b = model_batch(raw, stats, 11)
    x_t = torch.randn(8, 11, 80, 4)
    t = torch.full((8,), 0.3)
    out = model(b, x_t, t)
    assert out.shape == (8, 11, 80, 4) and torch.isfinite(out).all()
    # what a masked (absent) neighbour holds must not change the other agents' predictions
    b["agent_mask"][:, 10] = False
    base = model(b, x_t, t)
    x2 = x_t.clone()
    x2[:, 10] += 5.0
    b2 = dict(b, current_n=b["current_n"].clone())
    b2["current_n"][:, 10] += 3.0
    np.testing.assert_allclose(model(b2, x2, t)[:, :10].detach(), base[:, :10].detach(), atol=1e-5)
    # masked lanes likewise
    b3 = dict(b, lanes=b["lanes"].clone())
    b3["lanes"][~b["lane_mask"]] = 7.0
    np.testing.assert_allclose(model(b3, x_t, t).detach(), base.detach(), atol=1e-5)


def _gaussian(sigma0: float, mu: torch.Tensor):
    """Exact denoiser E[x0 | x_t] and probability-flow solution for data x0 ~ N(mu, sigma0^2)."""

    def denoise(x, t):
        a, s = sde.alpha(t), sde.sigma(t)
        return mu + (a * sigma0 ** 2 / (a ** 2 * sigma0 ** 2 + s ** 2)) * (x - a * mu)

    def flow(x_T, t_from, t_to):
        a, s = sde.alpha(t_from), sde.sigma(t_from)
        z = (x_T - a * mu) / math.sqrt(a ** 2 * sigma0 ** 2 + s ** 2)
        a, s = sde.alpha(t_to), sde.sigma(t_to)
        return a * mu + math.sqrt(a ** 2 * sigma0 ** 2 + s ** 2) * z

    return denoise, flow


def test_solver_recovers_the_posterior_mean_of_a_point_mass():
    mu = torch.tensor([1.5, -2.0, 0.3])
    denoise, _ = _gaussian(0.0, mu)
    out = sample(denoise, torch.randn(256, 3, generator=torch.Generator().manual_seed(0)), time_steps(10))
    assert (out - mu).abs().max() < 1e-4


def test_solver_is_second_order_on_a_gaussian():
    mu = torch.tensor([1.5, -2.0, 0.3])
    denoise, flow = _gaussian(0.5, mu)
    x_T = torch.randn(512, 3, generator=torch.Generator().manual_seed(0))
    errors = []
    for n in (10, 40, 80):
        times = time_steps(n)
        out = sample(denoise, x_T, times, final_denoise=False)
        errors.append(float((out - flow(x_T, times[0], times[-1])).abs().max()))
    assert errors[0] < 0.1 and errors[2] < 0.005
    assert errors[1] / errors[2] > 3.0  # halving the step size cuts the error about 4x


def test_hooks_see_and_change_the_x0_estimate():
    seen = []

    def on_x0(x0, t, i):
        seen.append(t)
        return x0 + 1.0 if t < 0.1 else None

    out = sample(lambda x, t: torch.zeros_like(x), torch.randn(4, 2), time_steps(10), on_x0=on_x0)
    assert len(seen) == 11 and seen[-1] == pytest.approx(1e-3)
    assert torch.allclose(out, torch.ones_like(out))  # guidance at the clean-sample level is not lost


def test_low_noise_schedule_concentrates_steps():
    t = time_steps(20, t_end=8e-4, schedule="low-noise")
    assert len(t) == 21 and t[0] == 1.0 and t[-1] == pytest.approx(8e-4)
    assert sum(1 for v in t[1:] if v <= 0.1) >= 15 and all(a > b for a, b in zip(t, t[1:]))


def test_a_few_training_steps_lower_the_loss(tiny_data):
    torch.manual_seed(0)
    arrays, raw, stats = _batch(tiny_data, n=16)
    model = DiffusionModel(ModelConfig(**SMALL))
    b = model_batch(raw, stats, 11)
    x0 = traj_to_model(raw["future"])
    t = torch.linspace(0.01, 0.9, len(x0))
    eps = torch.randn(x0.shape, generator=torch.Generator().manual_seed(1))
    before = float(x0_loss(model, b, x0, t, eps).detach())
    opt = torch.optim.AdamW(model.parameters(), 3e-3)
    for _ in range(30):
        loss = x0_loss(model, b, x0, t, eps)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(x0_loss(model, b, x0, t, eps)) < 0.7 * before


def test_train_resume_and_checkpoint_round_trip(tiny_data, tmp_path):
    cfg = TrainConfig(steps=4, eval_every=2, batch=4, dim=32, decoder_depth=2, threads=1)
    meta = train(tiny_data, tmp_path, cfg, progress=False)
    assert meta["step"] == 4 and len(meta["history"]) == 2 and "ade_cv" in meta["validation"]
    meta2 = train(tiny_data, tmp_path, TrainConfig(**{**cfg.__dict__, "steps": 6}), progress=False)
    assert meta2["step"] == 6 and len(meta2["history"]) == 3  # resumed, not restarted
    model, stats, obs_cfg, meta3, blob = checkpoint.load(tmp_path / "checkpoint.pt", use_ema=False)
    assert obs_cfg["num_neighbors"] == 16 and meta3["step"] == 6
    raw = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    for k, v in model.state_dict().items():
        assert torch.equal(v, raw["weights"][k])


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "sumo_bridge_cli", *args], capture_output=True, text=True, timeout=300)


def _one_line_error(proc, word):
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and word in proc.stderr


def test_bad_checkpoints_and_data_dirs(tmp_path, tiny_data):
    from planners.diffusion.planner import DiffusionPlanner
    from networks.errors import UserError

    with pytest.raises(UserError, match="does not exist"):
        DiffusionPlanner(tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(UserError, match="corrupted"):
        DiffusionPlanner(bad)
    train(tiny_data, tmp_path / "t", TrainConfig(steps=1, eval_every=1, batch=2, dim=32, decoder_depth=2,
                                                 threads=1), progress=False)
    with pytest.raises(UserError, match="holds a dit model"):
        DiffusionPlanner(tmp_path / "t" / "checkpoint.pt", decoder="ssds")
    (tmp_path / "empty").mkdir()
    _one_line_error(_cli("train", "--data", str(tmp_path / "empty"), "-o", str(tmp_path / "o")), "manifest")
    _one_line_error(_cli("train", "--decoder", "ssds", "--data", str(tiny_data), "-o", str(tmp_path / "t"),
                         "--steps", "2"), "dit")


def test_training_imports_neither_sumo_nor_shapely():
    """A GPU training machine may have torch but no SUMO and no shapely (docs/model.md): the training code must not need them."""
    import subprocess
    import sys

    code = ("import sys, planners.diffusion.train, sumo_bridge_cli.train; "
            "print(sorted(m for m in ('libsumo', 'sumolib', 'shapely', 'traci') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]", out
