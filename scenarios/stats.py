"""Confidence intervals over seeds: the one interval every table of the project prints."""
from __future__ import annotations

import math
from typing import Any, Iterable

import numpy as np


def _number(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def ci95(values: Iterable) -> tuple[int, float, float]:
    """n, mean and the half-width of the 95 % t confidence interval of the finite values (NaN with fewer than 2)."""
    x = np.array([_number(v) for v in values], dtype=float)
    x = x[np.isfinite(x)]
    n = int(x.size)
    if n == 0:
        return 0, math.nan, math.nan
    mean = float(x.mean())
    if n < 2:
        return n, mean, math.nan
    from scipy import stats

    return n, mean, float(stats.t.ppf(0.975, n - 1) * x.std(ddof=1) / math.sqrt(n))
