"""Renders for the HTML report: a GIF (or a PNG still) per gallery run, made once and cached by run.

A render's file name carries a digest of what it shows (the run log's and result's size and mtime, the
render settings and RENDER_VERSION), so a second report reuses every render whose run did not change and
a rescored or re-run job is drawn again. Gallery GIFs cover the seconds around the fault (the whole run is
one `sumo-bridge render` away), which keeps a large batch's report small and quick. They are drawn by
`scenarios.render` in worker processes, one run each, under a tqdm bar.
"""
from __future__ import annotations

import hashlib
import json
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

RENDER_VERSION = "1"  # bump when the look of a render changes, so cached files are drawn again
GIF_FPS = 5.0
BEFORE_S, AFTER_S = 8.0, 2.0  # the GIF window around the fault


@dataclass(frozen=True)
class MediaTask:
    """One render: a run directory drawn into `out` (.gif: the window around `t_focus`; .png: that moment)."""

    run_dir: str
    out: str
    t_focus: float | None
    fps: float = GIF_FPS
    before_s: float = BEFORE_S
    after_s: float = AFTER_S


def media_name(run_dir: Path, stem: str, ext: str, t_focus: float | None, fps: float = GIF_FPS) -> str:
    """`stem-<digest>.ext`: the digest changes whenever the run or the render settings do."""
    stats = [(p.name, p.stat().st_size, p.stat().st_mtime_ns) for p in (run_dir / "runlog.npz", run_dir / "result.json")]
    key = json.dumps([RENDER_VERSION, stats, ext, t_focus, fps, BEFORE_S, AFTER_S], sort_keys=True)
    return f"{stem}-{hashlib.sha1(key.encode()).hexdigest()[:10]}.{ext}"


def render_task(task: MediaTask) -> str:
    """Draw one task (in a worker): written to a temporary name first, so a killed report leaves no half GIF."""
    import numpy as np

    from ..render import FrameRenderer, default_png_step, frame_steps, load_run, write_gif, write_png

    view = load_run(task.run_dir)
    renderer = FrameRenderer(view)
    out = Path(task.out)
    part = out.with_name(f".{out.stem}.part{out.suffix}")
    if out.suffix == ".png":
        k = view.frame_at(min(max(task.t_focus, view.t0), view.t_end)) if task.t_focus is not None \
            else default_png_step(view)
        write_png(renderer.render(k), part)
    else:
        steps, seconds = frame_steps(view.log.num_steps, view.log.dt, task.fps)
        if task.t_focus is not None:
            t = view.log.t[steps]
            keep = (t >= task.t_focus - task.before_s) & (t <= task.t_focus + task.after_s)
            steps = steps[keep] if keep.any() else steps
        write_gif((renderer.render(int(k)) for k in np.asarray(steps)), part, seconds)
    os.replace(part, out)
    return task.out


def render_all(tasks: list[MediaTask], workers: int = 2, progress: bool = True) -> list[str]:
    """Draw every task whose file is not there yet; returns the files drawn now (the rest were cached)."""
    from tqdm import tqdm

    todo = [t for t in tasks if not Path(t.out).is_file()]
    if not todo:
        return []
    bar = tqdm(total=len(todo), desc="report renders", unit="run", disable=not progress, leave=False)
    done: list[str] = []
    try:
        if workers <= 1 or len(todo) == 1:
            for t in todo:
                done.append(render_task(t))
                bar.update()
        else:
            with ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=get_context("forkserver")) as pool:
                for fut in as_completed([pool.submit(render_task, t) for t in todo]):
                    done.append(fut.result())
                    bar.update()
    finally:
        bar.close()
    return done

