"""Renders of runs (PNG frames, GIF animations) and the plots of stress tests and guidance evaluation.

`render_run(RUN, "out.gif")` is the whole pipeline; `FrameRenderer` draws single frames for other uses;
`plots` holds generic figure functions of plain dicts and arrays. Everything uses matplotlib's Agg.
"""
from __future__ import annotations

from pathlib import Path

from .animation import RenderStats, check_output, frame_steps, write_gif, write_png
from .data import OVERLAYS, RunView, load_run
from .frame import FrameRenderer
from .style import DEFAULT_STYLE, Style

__all__ = ["render_run", "default_png_step", "FrameRenderer", "RunView", "load_run", "OVERLAYS", "Style",
           "DEFAULT_STYLE", "RenderStats", "write_gif", "write_png", "frame_steps"]


def default_png_step(view: RunView) -> int:
    """The step a PNG shows without --at: the first collision, else the lowest TTC, else the last step."""
    m = view.result.get("metrics") or {}
    cols = m.get("collisions") or []
    if cols and cols[0].get("frame") is not None:
        return int(min(c["frame"] for c in cols))
    ttc = ((m.get("metrics") or {}).get("ttc") or {}).get("min_ttc_frame")
    if ttc is not None:
        return int(ttc)
    return view.log.num_steps - 1


def render_run(run_dir: str | Path, out: str | Path, at: float | None = None, fps: float = 10.0,
               progress: bool = False, style: Style = DEFAULT_STYLE) -> RenderStats:
    """Render RUN to a .png (the step at `at` seconds) or a .gif (the whole run at real time)."""
    import time

    from tqdm import tqdm

    t_start = time.perf_counter()
    out = check_output(out)
    gif = out.suffix.lower() == ".gif"
    if gif and at is not None:
        from networks.errors import UserError

        raise UserError("--at picks one frame: use it with a .png output")
    view = load_run(run_dir)
    renderer = FrameRenderer(view, style)
    if not gif:
        k = view.frame_at(at) if at is not None else default_png_step(view)
        write_png(renderer.render(k), out)
        n = 1
    else:
        steps, seconds = frame_steps(view.log.num_steps, view.log.dt, fps)
        bar = tqdm(steps, desc="render", unit="frame", disable=not progress, leave=False)
        n = write_gif((renderer.render(k) for k in bar), out, seconds, style)
    return RenderStats(out, n, time.perf_counter() - t_start, (style.width_px, style.height_px))

