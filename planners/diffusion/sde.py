"""VP SDE with a linear beta schedule: marginal coefficients and the logSNR map.

The VP SDE of Song et al., Score-Based Generative Modeling through Stochastic Differential Equations (ICLR 2021).
"""
from __future__ import annotations

import math

import torch

BETA_0, BETA_1 = 0.1, 20.0
T_MIN = 5e-4  # training covers the whole range the samplers use, down to here


def log_alpha(t: torch.Tensor | float):
    return -(BETA_1 - BETA_0) * t ** 2 / 4.0 - BETA_0 * t / 2.0


def alpha(t):
    return torch.exp(log_alpha(t)) if torch.is_tensor(t) else math.exp(log_alpha(t))


def sigma(t):
    a = alpha(t)
    return torch.sqrt(1.0 - a ** 2) if torch.is_tensor(t) else math.sqrt(1.0 - a ** 2)


def lam(t: float) -> float:
    """logSNR / 2: log alpha - log sigma."""
    return log_alpha(t) - 0.5 * math.log(1.0 - math.exp(2.0 * log_alpha(t)))


def t_of_lambda(l: float) -> float:
    """Inverse of lam."""
    tmp = 2.0 * (BETA_1 - BETA_0) * math.log1p(math.exp(-2.0 * l))
    return tmp / (math.sqrt(BETA_0 ** 2 + tmp) + BETA_0) / (BETA_1 - BETA_0)


def noise(x0: torch.Tensor, t: torch.Tensor, eps: torch.Tensor | None = None) -> torch.Tensor:
    """Sample x_t ~ q(x_t | x0); t has one entry per batch row."""
    eps = torch.randn_like(x0) if eps is None else eps
    shape = (-1,) + (1,) * (x0.dim() - 1)
    return alpha(t).view(shape) * x0 + sigma(t).view(shape) * eps
