"""Drawing one frame of a run: a figure built once, whose per-frame artists are updated in place.

The map, legend and the strip's curves are added once; a frame only moves the camera, replaces the
vehicle boxes, plans, predictions and guidance targets and rewrites two texts. The frame comes back as
an [H, W, 3] uint8 array straight from the Agg canvas, so the pixel size is exactly the style's.
"""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")  # headless, whatever the user's default backend  # noqa: E402

import numpy as np  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.collections import LineCollection, PolyCollection  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from sumo_bridge.geometry import box_corners  # noqa: E402
from sumo_bridge.runlog import ROLE_ADVERSARY, ROLE_EGO  # noqa: E402

from . import camera  # noqa: E402
from .data import RunView  # noqa: E402
from .layers import draw_map  # noqa: E402
from .strip import ScoreStrip  # noqa: E402
from .style import DEFAULT_STYLE, Style  # noqa: E402

MAP_AXES = (0.0, 0.27, 1.0, 0.73)  # left, bottom, width, height in figure fractions
STRIP_AXES = (0.07, 0.06, 0.9, 0.15)
BAND_AXES = (0.07, 0.215, 0.9, 0.025)


def _finite_rows(xy: np.ndarray) -> np.ndarray:
    """Rows of [P, >=2] with finite x and y (plans are NaN-padded)."""
    xy = np.asarray(xy, float)[:, :2]
    return xy[np.isfinite(xy).all(1)]


class FrameRenderer:
    """Renders frames of one run; build once, call `render(k)` per frame."""

    def __init__(self, view: RunView, style: Style = DEFAULT_STYLE):
        self.view, self.style, log = view, style, view.log
        self.fig = Figure(figsize=style.figsize, dpi=style.dpi, facecolor=style.figure)
        self.canvas = FigureCanvasAgg(self.fig)
        self.ax = self.fig.add_axes(MAP_AXES)
        self.ax.set_facecolor(style.figure)
        self.ax.set_axis_off()
        self.ax.set_aspect("equal", adjustable="datalim")
        e = log.ego_index
        w, h = MAP_AXES[2] * style.width_px, MAP_AXES[3] * style.height_px
        self.limits = camera.follow(log.x[:, e], log.y[:, e], log.heading[:, e], style.view_width_m, h / w,
                                    style.lookahead_m)
        draw_map(self.ax, view.lanemap, style)
        self._colours = np.array([style.role_colours()[int(r)] for r in log.role], dtype=object)
        # draw order: ego on top, then the adversary, background below (so the ego's colour is visible)
        prio = np.select([log.role == ROLE_EGO, log.role == ROLE_ADVERSARY], [2, 1], 0)
        self._order = np.argsort(prio, kind="stable")
        self._boxes = PolyCollection([], edgecolors="none", zorder=5)
        self._fronts = LineCollection([], colors=style.front_edge, linewidths=1.5, zorder=5.5)
        self._preds = LineCollection([], colors=style.prediction, linewidths=1.2, zorder=3)
        for a in (self._boxes, self._fronts, self._preds):
            self.ax.add_collection(a, autolim=False)
        (self._ego_plan,) = self.ax.plot([], [], color=style.ego_plan, lw=2.0, zorder=4, solid_capstyle="round")
        (self._adv_plan,) = self.ax.plot([], [], color=style.adv_plan, lw=2.0, zorder=4, solid_capstyle="round")
        (self._guide,) = self.ax.plot([], [], color=style.guide_path, lw=1.6, ls="--", zorder=2)
        self._status = self.ax.text(0.01, 0.97, "", transform=self.ax.transAxes, va="top", ha="left",
                                    fontsize=9, color=style.text, family="monospace", zorder=10,
                                    bbox=dict(facecolor="white", alpha=0.75, edgecolor="none", pad=2))
        self._legend()
        self.strip = ScoreStrip(self.fig, view, style, STRIP_AXES, BAND_AXES)

    def _legend(self) -> None:
        s, ov = self.style, self.view.overlays
        handles = [Patch(color=s.ego, label="ego"), Patch(color=s.background, label="background"),
                   Line2D([], [], color=s.ego_plan, lw=2, label="ego plan")]
        if self.view.adversary_index is not None:
            handles.insert(1, Patch(color=s.adversary, label="adversary"))
        if "adv_plan" in ov:
            handles.append(Line2D([], [], color=s.adv_plan, lw=2, label="adversary plan"))
        if "neighbor_pred" in ov:
            handles.append(Line2D([], [], color=s.prediction, lw=1, label="predictions"))
        if "guide_path" in ov:
            handles.append(Line2D([], [], color=s.guide_path, lw=1.5, ls="--", label="guidance target"))
        self.ax.legend(handles=handles, loc="lower right", fontsize=7, framealpha=0.8, ncol=min(len(handles), 4))

    # --- per frame -------------------------------------------------------------------------

    def set_camera(self, k: int) -> None:
        x0, x1, y0, y1 = self.limits[k]
        self.ax.set_xlim(x0, x1)
        self.ax.set_ylim(y0, y1)

    def data_to_pixel(self, k: int, xy: np.ndarray) -> np.ndarray:
        """[P, 2] (column, row) image pixels of world points in frame k (row 0 at the top)."""
        self.set_camera(k)
        disp = self.ax.transData.transform(np.asarray(xy, float).reshape(-1, 2))
        return np.stack([disp[:, 0], self.style.height_px - disp[:, 1]], axis=-1)

    def _update(self, k: int) -> None:
        log, ov, s = self.view.log, self.view.overlays, self.style
        self.set_camera(k)
        order = self._order
        present = order[np.isfinite(log.x[k, order]) & np.isfinite(log.y[k, order])]
        corners = box_corners(log.x[k, present], log.y[k, present], log.heading[k, present],
                              log.length[present], log.width[present])  # [n, 4, 2]
        self._boxes.set_verts(list(corners))
        self._boxes.set_facecolor(list(self._colours[present]))
        self._fronts.set_segments(list(corners[:, [0, 3]]))
        plan = _finite_rows(log.ego_plan[k])
        self._ego_plan.set_data(plan[:, 0], plan[:, 1])
        adv = _finite_rows(ov["adv_plan"][k]) if "adv_plan" in ov else np.zeros((0, 2))
        self._adv_plan.set_data(adv[:, 0], adv[:, 1])
        if "neighbor_pred" in ov:
            segs = [_finite_rows(p) for p in ov["neighbor_pred"][k]]
            self._preds.set_segments([p for p in segs if len(p) >= 2])
        if "guide_path" in ov:
            g = ov["guide_path"]
            g = _finite_rows(g[k] if g.ndim == 3 else g)
            self._guide.set_data(g[:, 0], g[:, 1])
        self._status.set_text(self._status_text(k))
        self.strip.update(k)

    def _status_text(self, k: int) -> str:
        log, e, a = self.view.log, self.view.log.ego_index, self.view.adversary_index
        v = log.speed[k, e]
        parts = [f"t {log.t[k]:5.1f} s", f"ego {v:4.1f} m/s" if np.isfinite(v) else "ego --"]
        if a is not None and np.isfinite(log.speed[k, a]):
            parts.append(f"adv {log.speed[k, a]:4.1f} m/s")
        planner = self.view.result.get("config", {}).get("planner")
        if planner:
            parts.append(str(planner))
        return "  ".join(parts)

    def render(self, k: int) -> np.ndarray:
        """Frame k as an [H, W, 3] uint8 image."""
        self._update(int(k))
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[:, :, :3].copy()
