"""Colours, line styles and sizes of every render, in one place so plots, frames and tests agree on them.

Renders are shown to others, printed and projected: each role differs in more than its hue (the ego's box is
light with a white outline, the adversary's dark with a black one; the ego's plan is a solid line with round
markers, the adversary's a dashed line with triangles), so they stay apart in greyscale and for colour-blind
readers.
"""
from __future__ import annotations

from dataclasses import dataclass

from matplotlib.colors import is_color_like, to_rgb

from sumo_bridge.runlog import ROLE_ADVERSARY, ROLE_BACKGROUND, ROLE_EGO


@dataclass(frozen=True)
class Style:
    """Figure geometry and palette. Role colours are kept far apart so a test can find the ego by colour."""

    width_px: int = 800
    height_px: int = 450
    dpi: int = 100
    view_width_m: float = 110.0  # camera window across, metres
    lookahead_m: float = 20.0  # camera centre ahead of the ego, so more road ahead than behind
    figure: str = "#eef0e8"
    road: str = "#b4b6b8"
    junction: str = "#a9abad"
    marking: str = "#ffffff"
    ego: str = "#5b9dff"  # greyscale ~148: lighter than every other vehicle
    adversary: str = "#b0101e"  # greyscale ~55: the darkest vehicle
    background: str = "#625e6b"  # greyscale ~97, between the two
    front_edge: str = "#111111"
    ego_plan: str = "#00c2d6"
    adv_plan: str = "#ff8c00"
    ego_outline: str = "#ffffff"
    adversary_outline: str = "#000000"
    ego_plan_dash: tuple = ()  # solid
    adv_plan_dash: tuple = (5.0, 2.5)  # dashed, in line widths
    ego_plan_marker: str = "o"
    adv_plan_marker: str = "^"
    plan_marker_every_s: float = 1.0  # a marker per second of plan: the spacing shows the planned speed
    font_pt: float = 8.0  # legend and strip text; >= 8 pt stays readable at 800 px
    prediction: str = "#9b59b6"
    guide_path: str = "#1ea84a"
    guide_speed: str = "#1ea84a"
    text: str = "#222222"
    band_ok: str = "#9bd39b"
    band_ttc: str = "#f0b030"
    band_collision: str = "#d01010"
    band_absent: str = "#cccccc"

    @property
    def figsize(self) -> tuple[float, float]:
        return self.width_px / self.dpi, self.height_px / self.dpi

    def role_colours(self) -> dict[int, str]:
        return {ROLE_EGO: self.ego, ROLE_ADVERSARY: self.adversary, ROLE_BACKGROUND: self.background}

    def palette(self) -> list[tuple[int, int, int]]:
        """Every named colour as 0-255 RGB: seeds the GIF palette so no colour is lost to quantisation."""
        names = [f for f in self.__dataclass_fields__ if isinstance(getattr(self, f), str) and not f.endswith("_marker")
                 and is_color_like(getattr(self, f))]
        return [tuple(int(round(255 * c)) for c in to_rgb(getattr(self, n))) for n in names]


DEFAULT_STYLE = Style()
