"""DPM-Solver++ 2M in data-prediction form, with hooks where guidance plugs in (Lu et al., DPM-Solver++, 2022).

`denoise(x_t, t) -> x0` is the model. `on_x0(x0, t, i)` may return a modified x0 estimate (DPS-style
guidance acts here, on the clean sample, with explicit step sizes); `on_step(x, t, i)` sees each new x_t.
"""
from __future__ import annotations

import math
from typing import Callable

import torch

from . import sde

Denoiser = Callable[[torch.Tensor, float], torch.Tensor]
Hook = Callable[[torch.Tensor, float, int], torch.Tensor | None]


def time_steps(steps: int = 10, t_start: float = 1.0, t_end: float = 1e-3, schedule: str = "logsnr") -> list[float]:
    """steps + 1 times from t_start to t_end.

    "logsnr": uniform in logSNR. "low-noise": a quarter of the steps down to t = 0.1, the rest
    uniform in logSNR over [t_end, 0.1], where guidance at the clean-sample level does its work.
    """
    if schedule == "logsnr":
        ls = torch.linspace(sde.lam(t_start), sde.lam(t_end), steps + 1).tolist()
    elif schedule == "low-noise":
        hi = max(1, steps // 4)
        mid = min(0.1, t_start)
        ls = torch.linspace(sde.lam(t_start), sde.lam(mid), hi + 1).tolist()[:-1]
        ls += torch.linspace(sde.lam(mid), sde.lam(t_end), steps - hi + 1).tolist()
    else:
        raise ValueError(f"unknown schedule {schedule!r}: logsnr or low-noise")
    return [t_start] + [sde.t_of_lambda(l) for l in ls[1:-1]] + [t_end]


def model_calls(steps: int, final_denoise: bool = True) -> int:
    """Denoiser calls of `sample` over steps + 1 times: one per step, and the final x0 estimate."""
    return steps + int(final_denoise)


@torch.no_grad()
def sample(denoise: Denoiser, x_T: torch.Tensor, times: list[float], on_x0: Hook | None = None,
           on_step: Hook | None = None, final_denoise: bool = True) -> torch.Tensor:
    """Integrate the probability-flow ODE from x_T at times[0] to times[-1] with DPM-Solver++ 2M."""
    x = x_T
    prev_d, prev_h = None, None
    for i in range(len(times) - 1):
        s, t = times[i], times[i + 1]
        d = denoise(x, s)
        if on_x0 is not None:
            d = _apply(on_x0, d, s, i)
        h = sde.lam(t) - sde.lam(s)
        a_t, sig_s, sig_t = sde.alpha(t), sde.sigma(s), sde.sigma(t)
        if prev_d is None:
            x = (sig_t / sig_s) * x - a_t * math.expm1(-h) * d
        else:
            r = prev_h / h
            dd = (1.0 + 1.0 / (2.0 * r)) * d - (1.0 / (2.0 * r)) * prev_d
            x = (sig_t / sig_s) * x - a_t * math.expm1(-h) * dd
        prev_d, prev_h = d, h
        if on_step is not None:
            x = _apply(on_step, x, t, i)
    if final_denoise:
        x = denoise(x, times[-1])
        if on_x0 is not None:
            x = _apply(on_x0, x, times[-1], len(times) - 1)
    return x


def _apply(hook: Hook, value: torch.Tensor, t: float, i: int) -> torch.Tensor:
    out = hook(value, t, i)
    return value if out is None else out
