"""The adversary's realism histograms against its reference, as inline SVG polylines for a job page.

A reader who sees "realism 0.52" wants to see why: the adversary's longitudinal and lateral acceleration, jerk
and speed beside those of the traffic it is measured against (scenarios.metrics.realism), on the same bins.
"""
from __future__ import annotations

import math

from ..metrics.realism import BINS, RANGES

WIDTH, HEIGHT = 220.0, 80.0
UNITS = {"acc_lon": "m/s²", "acc_lat": "m/s²", "jerk": "m/s³", "speed": "m/s"}


def _steps(shares: list[float], top: float) -> str:
    """SVG polyline points of a histogram drawn as steps, scaled so `top` reaches the plot's top."""
    w = WIDTH / BINS
    pts = [(0.0, HEIGHT)]
    for i, p in enumerate(shares):
        y = HEIGHT * (1.0 - p / top)
        pts += [(i * w, y), ((i + 1) * w, y)]
    pts.append((WIDTH, HEIGHT))
    return " ".join(f"{x:.1f},{y:.1f}" for x, y in pts)


def realism_panels(run: dict) -> list[dict]:
    """One panel per term: its range and unit, the two step lines and the term's deviation; [] when the run
    carries no histograms (no adversary, or a run recorded before they were kept)."""
    hist = run.get("realism_hist") or {}
    adv, ref = hist.get("adversary") or {}, hist.get("reference") or {}
    dev = run.get("realism") or {}
    panels = []
    for name, (lo, hi) in RANGES.items():
        a, r = adv.get(name), ref.get(name)
        if not a or not r or not all(math.isfinite(x) for x in [*a, *r]):
            continue
        top = max(max(a), max(r), 1e-9)
        panels.append({"name": name, "unit": UNITS[name], "lo": lo, "hi": hi, "width": WIDTH, "height": HEIGHT,
                       "adversary": _steps(a, top), "reference": _steps(r, top),
                       "deviation": f"{dev[name]:.2f}" if isinstance(dev.get(name), (int, float)) else "-"})
    return panels
