"""Figures for experiments, as generic functions of plain dicts and arrays (no run directories needed).

Used by `stress` (per scenario type, No-Adv against Adv) and by the guidance evaluation (metrics over a
guidance scale, and trade-offs such as realism against criticality). Each returns the Figure and writes
a PNG when `out` is given. A value can be one number or a sequence of per-run numbers: sequences are
shown as their mean with a standard-deviation bar or band.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence, Union

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from networks.errors import UserError  # noqa: E402

Value = Union[float, Sequence[float], np.ndarray]
CONDITION_COLOURS = {"No-Adv": "#7f8c8d", "Adv": "#e0162b"}
CYCLE = ["#1560ff", "#e0162b", "#1ea84a", "#ff8c00", "#9b59b6", "#4d4a57", "#00c2d6", "#b8860b"]


def mean_std(v: Value) -> tuple[float, float]:
    """(mean, std) of a number or of per-run numbers, NaNs ignored; (nan, 0) when there are none."""
    a = np.asarray(v, float).ravel()
    a = a[np.isfinite(a)]
    if not len(a):
        return float("nan"), 0.0
    return float(a.mean()), float(a.std()) if len(a) > 1 else 0.0


def save_png(fig: Figure, out: str | Path | None, dpi: int = 120) -> Figure:
    if out is None:
        return fig
    out = Path(out)
    if out.suffix.lower() != ".png":
        raise UserError(f"plots are written as PNG, got {out.name!r}")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=dpi)
    except OSError as err:
        raise UserError(f"cannot write {out}: {err.strerror or err}") from err
    return fig


def _figure(n_panels: int, panel_w: float = 4.0, panel_h: float = 3.0) -> tuple[Figure, list]:
    fig = Figure(figsize=(panel_w * n_panels, panel_h), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, n_panels, squeeze=False)[0]
    return fig, list(axes)


def stress_bars(results: Mapping[str, Mapping[str, Mapping[str, Value]]], metrics: Sequence[str],
                conditions: Sequence[str] = ("No-Adv", "Adv"), out: str | Path | None = None,
                title: str | None = None, labels: Mapping[str, str] | None = None) -> Figure:
    """Grouped bars, one panel per metric: results[scenario_type][condition][metric] -> value(s).

    Missing entries leave a gap; per-run sequences get a mean bar with a std error bar and the
    per-run points on top, so a reader sees the spread as well as the mean."""
    if not metrics:
        raise ValueError("stress_bars needs at least one metric")
    types = list(results)
    fig, axes = _figure(len(metrics), panel_w=max(3.5, 1.1 * len(types) + 1.5))
    width = 0.8 / max(1, len(conditions))
    x = np.arange(len(types))
    for ax, metric in zip(axes, metrics):
        for c, cond in enumerate(conditions):
            vals = [results[t].get(cond, {}).get(metric, np.nan) for t in types]
            stats = np.array([mean_std(v) for v in vals]).reshape(-1, 2)
            pos = x - 0.4 + width * (c + 0.5)
            colour = CONDITION_COLOURS.get(cond, CYCLE[c % len(CYCLE)])
            ax.bar(pos, stats[:, 0], width * 0.92, yerr=stats[:, 1], color=colour, label=cond,
                   capsize=3, error_kw={"lw": 0.8})
            for p, v in zip(pos, vals):
                pts = np.asarray(v, float).ravel()
                if len(pts) > 1:
                    ax.plot(np.full(len(pts), p), pts, ".", color="black", ms=2.5, alpha=0.6)
        ax.set_xticks(x, types, rotation=20 if len(types) > 3 else 0, ha="right" if len(types) > 3 else "center")
        ax.set_title((labels or {}).get(metric, metric), fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside right upper", fontsize=8)
    if title:
        fig.suptitle(title)
    return save_png(fig, out)


def guidance_curves(x: Sequence[float], series: Mapping[str, Value], xlabel: str, ylabel: str,
                    out: str | Path | None = None, title: str | None = None, log_x: bool = False) -> Figure:
    """Lines of a metric against a guidance parameter (scale, steps): series[label] is [K] or [R, K]
    (R runs), the latter drawn as mean with a +-std band."""
    x = np.asarray(x, float)
    fig, (ax,) = _figure(1, 5.0, 3.4)
    for i, (label, v) in enumerate(series.items()):
        a = np.asarray(v, float)
        a = a[None] if a.ndim == 1 else a
        if a.shape[-1] != len(x):
            raise ValueError(f"series {label!r} has {a.shape[-1]} points, x has {len(x)}")
        mean = np.nanmean(a, axis=0)
        colour = CYCLE[i % len(CYCLE)]
        ax.plot(x, mean, marker="o", ms=3, color=colour, label=label)
        if len(a) > 1:
            std = np.nanstd(a, axis=0)
            ax.fill_between(x, mean - std, mean + std, color=colour, alpha=0.2, lw=0)
    if log_x:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    return save_png(fig, out)


def guidance_tradeoff(points: Mapping[str, tuple[Value, Value]], xlabel: str, ylabel: str,
                      out: str | Path | None = None, title: str | None = None) -> Figure:
    """One labelled point per method or setting: points[label] = (x, y), each a number or per-run
    numbers (then mean with std bars), e.g. realism deviation against collision rate."""
    fig, (ax,) = _figure(1, 4.6, 3.6)
    for i, (label, (vx, vy)) in enumerate(points.items()):
        (mx, sx), (my, sy) = mean_std(vx), mean_std(vy)
        colour = CYCLE[i % len(CYCLE)]
        ax.errorbar([mx], [my], xerr=[sx], yerr=[sy], fmt="o", color=colour, capsize=3, label=label)
        ax.annotate(label, (mx, my), textcoords="offset points", xytext=(5, 4), fontsize=8)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title)
    return save_png(fig, out)
