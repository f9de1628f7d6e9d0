"""The strip under the map: speeds over the whole run, a per-frame status band, the score and a cursor.

Curves and the band are drawn once; a frame moves the cursor and the guidance speed profile only.
The band colours each step by what the nuPlan metrics see there: collision, TTC under the bound, fine,
or no ego; the title line gives the run's final score and the multipliers that failed. The band's key is
in the figure's legend row (band_handles), not beside the title line, where a long score line ran into it.
"""
from __future__ import annotations

import numpy as np
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from scenarios.metrics._common import ego_overlaps
from scenarios.metrics.ttc import TTC_BOUND, time_to_collision

from .data import RunView
from .style import Style

BAND_OK, BAND_TTC, BAND_COLLISION, BAND_ABSENT = 0, 1, 2, 3


def band_handles(style: Style) -> list[Patch]:
    """Legend entries of the status band."""
    return [Patch(color=style.band_ok, label="band: ok"), Patch(color=style.band_ttc, label=f"TTC < {TTC_BOUND:g} s"),
            Patch(color=style.band_collision, label="collision")]


def fit_text(artist, width_px: float) -> None:
    """Cut a figure text (with an ellipsis) until its drawn width fits `width_px`: measured, since the
    monospace font matplotlib finds varies by machine."""
    renderer = artist.figure.canvas.get_renderer()
    full = artist.get_text()
    lo, hi = 0, len(full)
    if artist.get_window_extent(renderer).width <= width_px:
        return
    while lo < hi:  # the longest prefix that fits, ellipsis included
        mid = (lo + hi + 1) // 2
        artist.set_text(full[:mid] + "…")
        lo, hi = (mid, hi) if artist.get_window_extent(renderer).width <= width_px else (lo, mid - 1)
    artist.set_text(full[:lo] + "…")


def status_band(view: RunView) -> np.ndarray:
    """[T] int per-step status (BAND_*), from the same metric functions that score the run."""
    log = view.log
    e = log.ego_index
    overlap = ego_overlaps(log)
    ttc, _ = time_to_collision(log, view.lanemap, overlaps=overlap)
    band = np.full(log.num_steps, BAND_OK)
    band[ttc <= TTC_BOUND + 1e-9] = BAND_TTC
    band[overlap.any(1)] = BAND_COLLISION
    band[~(np.isfinite(log.x[:, e]) & np.isfinite(log.y[:, e]))] = BAND_ABSENT
    return band


def score_line(result: dict) -> str:
    """'score 87.3 | failed: drivable_area' from result.json's metrics ('' when there are none)."""
    m = result.get("metrics") or {}
    if "score" not in m:
        return ""
    failed = [k for k, v in (m.get("multipliers") or {}).items() if v < 1.0]
    parts = [f"score {100.0 * m['score']:.2f}"]
    if failed:
        parts.append("x0: " + ", ".join(failed))
    weighted = m.get("weighted") or {}
    if weighted:
        parts.append(" ".join(f"{k} {v:.2f}" for k, v in weighted.items()))
    ttc = m.get("min_ttc")
    if ttc is not None and np.isfinite(ttc):
        parts.append(f"min TTC {ttc:.2f} s")
    return "  |  ".join(parts)


class ScoreStrip:
    def __init__(self, fig: Figure, view: RunView, style: Style, rect, band_rect):
        self.view, log = view, view.log
        t0, t1 = view.t0, max(view.t_end, view.t0 + log.dt)
        e, a = log.ego_index, view.adversary_index
        ax = self.ax = fig.add_axes(rect)
        ax.set_facecolor("white")
        ax.plot(log.t, log.speed[:, e], color=style.ego, lw=1.4, label="ego speed")
        if a is not None:
            ax.plot(log.t, log.speed[:, a], color=style.adversary, lw=1.2, ls=(0, style.adv_plan_dash),
                    label="adversary speed")
        vmax = np.nanmax(np.concatenate([log.speed[:, e], log.speed[:, a] if a is not None else []]))
        ax.set_xlim(t0, t1)
        ax.set_ylim(0.0, max(5.0, 1.15 * float(np.nan_to_num(vmax))))
        ax.set_ylabel("m/s", fontsize=style.font_pt, labelpad=1)
        ax.tick_params(labelsize=style.font_pt, pad=1, length=2)
        (self._speed_guide,) = ax.plot([], [], color=style.guide_speed, lw=1.2, ls="--", animated=True)
        self._cursor = ax.axvline(t0, color=style.text, lw=1.0, animated=True)
        for ev in view.log.events:
            if "collision" in str(ev.get("kind", "")):
                ax.axvline(float(ev["t"]), color=style.band_collision, lw=0.8, ls=":")
        band_ax = fig.add_axes(band_rect, sharex=ax)
        band_ax.set_axis_off()
        colours = np.array([to_rgb(c) for c in (style.band_ok, style.band_ttc, style.band_collision,
                                                style.band_absent)])
        band_ax.imshow(colours[status_band(view)][None], aspect="auto", interpolation="nearest",
                       extent=(t0 - 0.5 * log.dt, t1 + 0.5 * log.dt, 0, 1))
        band_ax.set_xlim(t0, t1)
        self.title = fig.text(band_rect[0], band_rect[1] + band_rect[3] + 0.006, score_line(view.result),
                              fontsize=style.font_pt, color=style.text, family="monospace", va="bottom")
        fit_text(self.title, band_rect[2] * style.width_px)

    def draw_animated(self) -> None:
        """Draw the per-frame artists (cursor, guidance speed) over the restored static strip."""
        self.ax.draw_artist(self._speed_guide)
        self.ax.draw_artist(self._cursor)

    def update(self, k: int) -> None:
        log, ov = self.view.log, self.view.overlays
        t = float(log.t[k])
        self._cursor.set_xdata([t, t])
        if "guide_speed" in ov:
            prof = np.asarray(ov["guide_speed"][k], float)
            ts = t + log.dt * np.arange(len(prof))
            ok = np.isfinite(prof)
            self._speed_guide.set_data(ts[ok], prof[ok])
