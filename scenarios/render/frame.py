"""Drawing one frame of a run: a figure built once, whose per-frame artists are updated in place.

The map, legend and the strip's curves are added once; a frame only moves the camera, replaces the
vehicle boxes, plans, predictions and guidance targets and rewrites two texts. Everything that does not
change (the legend row, the strip's axes, curves, band and score line: most of the figure's text) is
rasterised once and restored per frame, and only the map and the strip's cursor are drawn again, which
keeps a GIF frame cheap. The frame comes back as an [H, W, 3] uint8 array straight from the Agg canvas, so
the pixel size is exactly the style's.

Layout, top to bottom: the legend row (outside the map), the map, the score line, the status band, the
speed strip; no two of them overlap whatever the score line says.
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
from .strip import ScoreStrip, band_handles  # noqa: E402
from .style import DEFAULT_STYLE, Style  # noqa: E402

LEGEND_TOP = 0.995  # the legend row hangs from here (figure fraction) down to the map
MAP_AXES = (0.0, 0.30, 1.0, 0.615)  # left, bottom, width, height in figure fractions
STRIP_AXES = (0.07, 0.06, 0.9, 0.16)
BAND_AXES = (0.07, 0.232, 0.9, 0.025)  # the score line sits between the band and the map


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
        outline = {ROLE_EGO: (style.ego_outline, 1.4), ROLE_ADVERSARY: (style.adversary_outline, 1.4)}
        self._edges = np.array([outline.get(int(r), ("none", 0.0))[0] for r in log.role], dtype=object)
        self._edge_widths = np.array([outline.get(int(r), ("none", 0.0))[1] for r in log.role])
        self._boxes = PolyCollection([], zorder=5)
        self._fronts = LineCollection([], colors=style.front_edge, linewidths=1.5, zorder=5.5)
        self._preds = LineCollection([], colors=style.prediction, linewidths=1.2, zorder=3)
        for a in (self._boxes, self._fronts, self._preds):
            self.ax.add_collection(a, autolim=False)
        (self._ego_plan,) = self.ax.plot([], [], **plan_style(style, "ego", log.dt), zorder=4)
        (self._adv_plan,) = self.ax.plot([], [], **plan_style(style, "adv", log.dt), zorder=4.1)
        (self._guide,) = self.ax.plot([], [], color=style.guide_path, lw=1.6, ls="--", zorder=2)
        self._status = self.ax.text(0.01, 0.97, "", transform=self.ax.transAxes, va="top", ha="left",
                                    fontsize=9, color=style.text, family="monospace", zorder=10,
                                    bbox=dict(facecolor="white", alpha=0.75, edgecolor="none", pad=2))
        self.strip = ScoreStrip(self.fig, view, style, STRIP_AXES, BAND_AXES)
        self.legend = self._legend()
        self.ax.set_animated(True)  # drawn per frame over the static background (see render)
        self._background = None

    def _legend(self):
        """One row (two when long) above the map: nothing covers the road or the strip's text."""
        s, ov = self.style, self.view.overlays
        handles = [Patch(facecolor=s.ego, edgecolor=s.ego_outline, label="ego"),
                   Patch(color=s.background, label="background"),
                   Line2D([], [], **plan_style(s, "ego", 0.5), label="ego plan")]
        if self.view.adversary_index is not None:
            handles.insert(1, Patch(facecolor=s.adversary, edgecolor=s.adversary_outline, label="adversary"))
        if "adv_plan" in ov:
            handles.append(Line2D([], [], **plan_style(s, "adv", 0.5), label="adversary plan"))
        if "neighbor_pred" in ov:
            handles.append(Line2D([], [], color=s.prediction, lw=1, label="predictions"))
        if "guide_path" in ov:
            handles.append(Line2D([], [], color=s.guide_path, lw=1.5, ls="--", label="guidance target"))
        handles += band_handles(s)
        ncol = len(handles) if len(handles) <= 7 else -(-len(handles) // 2)
        return self.fig.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, LEGEND_TOP), ncol=ncol,
                               fontsize=s.font_pt, frameon=False, handlelength=2.4, columnspacing=1.2,
                               borderaxespad=0.0, handletextpad=0.5, borderpad=0.2, labelspacing=0.3)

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
        x0, x1, y0, y1 = self.limits[k]
        pad = 0.5 * float(np.nanmax(log.length, initial=10.0)) + 1.0  # a box whose centre is off-screen may show
        xs, ys = log.x[k, order], log.y[k, order]
        present = order[np.isfinite(xs) & np.isfinite(ys) & (xs > x0 - pad) & (xs < x1 + pad) & (ys > y0 - pad)
                        & (ys < y1 + pad)]  # only what the camera sees: a long network has hundreds of cars
        corners = box_corners(log.x[k, present], log.y[k, present], log.heading[k, present],
                              log.length[present], log.width[present])  # [n, 4, 2]
        self._boxes.set_verts(list(corners))
        self._boxes.set_facecolor(list(self._colours[present]))
        self._boxes.set_edgecolor(list(self._edges[present]))
        self._boxes.set_linewidth(self._edge_widths[present])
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
        """Frame k as an [H, W, 3] uint8 image: the static background restored, the map and cursor drawn."""
        self._update(int(k))
        if self._background is None:
            self.canvas.draw()  # every artist not marked animated: legend, strip, band, score line
            self._background = self.canvas.copy_from_bbox(self.fig.bbox)
        else:
            self.canvas.restore_region(self._background)
        self.fig.draw_artist(self.ax)
        self.strip.draw_animated()
        return np.asarray(self.canvas.buffer_rgba())[:, :, :3].copy()


def plan_style(style: Style, who: str, dt: float) -> dict:
    """Line2D keywords of a plan: solid with circles (ego) or dashed with triangles (adversary), a marker
    each `plan_marker_every_s` of plan (plans are recorded at the step dt)."""
    every = max(1, int(round(style.plan_marker_every_s / dt)))
    colour, dash, marker = ((style.ego_plan, style.ego_plan_dash, style.ego_plan_marker) if who == "ego" else
                            (style.adv_plan, style.adv_plan_dash, style.adv_plan_marker))
    return dict(color=colour, lw=2.0, ls=(0, dash) if dash else "-", marker=marker, markevery=every, ms=5.0,
                markeredgecolor=style.text, markeredgewidth=0.6, solid_capstyle="round", dash_capstyle="butt")
