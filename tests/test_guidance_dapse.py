"""DAPSE on a 2-D Gaussian prior with a quadratic energy: the analytic tilted Gaussian comes out.

With the exact denoiser (posterior mean, "tweedie") and r_t = the true posterior std, each annealing
level samples p(x0 | x_t) of the tilted distribution exactly at Langevin convergence.
"""
from __future__ import annotations

import pytest
import torch

from planners.diffusion import sde
from planners.guidance.dapse import PRESETS, DAPSEConfig, dapse_sample, levels

torch.set_num_threads(1)
MU0 = torch.tensor([1.0, -0.5], dtype=torch.float64)
S0 = 0.6
A = torch.tensor([[2.0, 0.5], [0.5, 1.0]], dtype=torch.float64)
C = torch.tensor([-0.5, 1.0], dtype=torch.float64)
BETA = 1.0


def denoise(x, t):
    a, s = sde.alpha(t), sde.sigma(t)
    return MU0 + (S0 ** 2 * a / (a * a * S0 ** 2 + s * s)) * (x - a * MU0)


def energy(x):
    d = x - C
    return 0.5 * ((d @ A) * d).sum(-1)


def r_exact(t):
    a, s = sde.alpha(t), sde.sigma(t)
    return (1 / S0 ** 2 + a * a / (s * s)) ** -0.5


@pytest.mark.slow
def test_dapse_matches_tilted_gaussian():
    cov = torch.linalg.inv(torch.eye(2, dtype=torch.float64) / S0 ** 2 + BETA * A)
    mean = cov @ (MU0 / S0 ** 2 + BETA * A @ C)
    cfg = DAPSEConfig(levels=5, t_max=1.0, t_min=0.01, J=150, eta=0.1, eta_end=1.0, beta=BETA, final="langevin",
                      r_t=r_exact, x0_hat="tweedie", energy_clip=None)
    g = torch.Generator().manual_seed(0)
    x = dapse_sample(denoise, torch.randn(3000, 2, dtype=torch.float64, generator=g), energy, cfg, generator=g)
    assert torch.allclose(x.mean(0), mean, atol=0.04), (x.mean(0), mean)
    assert torch.allclose(torch.cov(x.T), cov, atol=0.03), (torch.cov(x.T), cov)
    # beta = 0 gives back the prior
    cfg0 = DAPSEConfig(**{**cfg.__dict__, "beta": 0.0})
    x0 = dapse_sample(denoise, torch.randn(3000, 2, dtype=torch.float64, generator=g), energy, cfg0, generator=g)
    assert torch.allclose(x0.mean(0), MU0, atol=0.04)
    assert torch.allclose(torch.cov(x0.T), S0 ** 2 * torch.eye(2, dtype=torch.float64), atol=0.03)


def test_levels_and_presets():
    ts = levels(DAPSEConfig(levels=4, t_max=1.0, t_min=0.02))
    assert ts[0] == 1.0 and abs(ts[-1] - 0.02) < 1e-12 and all(a > b for a, b in zip(ts, ts[1:]))
    for p in PRESETS.values():
        DAPSEConfig(**p)


# The "paper" preset (the paper's update as written, sized for a planner: 4 levels x 10 Langevin steps, absolute
# eta = 1e-3, r_t = sigma/alpha uncapped, full noise) on the same toy, measured with 4000 samples (seed 0) and
# stated in docs/guidance.md: 40 steps of size 1e-3 barely tilt the prior - the mean stays 0.54 from the tilted
# mean and the covariance (sqrt of the determinant ratio) is 0.73 of the tilted one. The Tweedie variant above,
# run to convergence, is exact.
PAPER_TOY = {"mean_error": 0.54, "cov_ratio": 0.73}


def test_paper_preset_errors_on_the_gaussian_toy_are_as_stated():
    cov = torch.linalg.inv(torch.eye(2, dtype=torch.float64) / S0 ** 2 + BETA * A)
    mean = cov @ (MU0 / S0 ** 2 + BETA * A @ C)
    cfg = DAPSEConfig(**{**PRESETS["paper"], "beta": BETA})
    g = torch.Generator().manual_seed(0)
    x = dapse_sample(denoise, torch.randn(4000, 2, dtype=torch.float64, generator=g), energy, cfg, generator=g,
                     clip_scale=1.0)
    err = float((x.mean(0) - mean).norm())
    ratio = float((torch.det(torch.cov(x.T)) / torch.det(cov)).sqrt())
    assert err == pytest.approx(PAPER_TOY["mean_error"], abs=0.03)
    assert ratio == pytest.approx(PAPER_TOY["cov_ratio"], abs=0.03)
