"""Time `render` on a 20 s run: the GIF of the whole run (target: 30 s or less) and one PNG frame.

Run: python benchmarks/bench_render.py [--run RUN_DIR] [--fps 10]
Without --run it first makes a 20 s IDM run on highway-3lane in a temporary folder (not timed).
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", default=None, help="an existing run directory (default: make a 20 s run)")
    ap.add_argument("--fps", type=float, default=10.0)
    args = ap.parse_args()
    from scenarios.render import render_run

    with tempfile.TemporaryDirectory() as tmp:
        run = args.run
        if run is None:
            from scenarios.scene_config import SceneConfig
            from scenarios.closed_loop import RunSetup, run as run_setup
            from scenarios.scene import SceneWorld

            run = run_setup(RunSetup(SceneWorld.of(SceneConfig(duration=20.0)), "idm", progress=False), tmp).run_dir
        gif = render_run(run, Path(tmp) / "run.gif", fps=args.fps)
        t0 = time.perf_counter()
        render_run(run, Path(tmp) / "frame.png")
        png_s = time.perf_counter() - t0
        size = (Path(tmp) / "run.gif").stat().st_size / 1e6
        w, h = gif.size
        print(f"GIF: {gif.frames} frames ({w}x{h} px) in {gif.seconds:.1f} s wall "
              f"({1000 * gif.seconds / gif.frames:.0f} ms per frame, loading included), {size:.1f} MB; "
              f"target <= 30 s: {'ok' if gif.seconds <= 30 else 'MISSED'}")
        print(f"PNG: one frame in {png_s:.2f} s (loading the run and the network included)")


if __name__ == "__main__":
    main()
