"""`sumo-bridge render`: a run directory as a PNG (one moment) or a GIF (the whole run, real time)."""
from __future__ import annotations

from networks.bounds import Bound

from .args import number, writable_file


def add_parser(sub) -> None:
    p = sub.add_parser("render", help="draw a run as a PNG frame or a GIF animation",
                       description="Draw RUN (a run directory): lanes, ego / adversary / background vehicles, "
                                   "the ego's plan, the adversary's guided trajectory, predictions and guidance "
                                   "targets when recorded, speeds and a score strip; the camera follows the ego.")
    p.add_argument("run", metavar="RUN", help="run directory (holds result.json and runlog.npz)")
    p.add_argument("-o", "--out", required=True, metavar="FILE", help="output .gif or .png file")
    p.add_argument("--at", type=number(Bound(0.0, 1e6)), default=None, metavar="SECONDS",
                   help="PNG only: the moment to draw (default: first collision, else lowest TTC, else the end)")
    p.add_argument("--fps", type=number(Bound(0.0, 100.0, above=True)), default=10.0,
                   help="GIF frames per second at real-time playback; lower skips steps (default 10)")
    p.add_argument("--width", type=number(Bound(0.0, 100_000.0, above=True)), default=None, metavar="METRES", help="camera window across (default 110)")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no summary line")
    p.set_defaults(func=execute)


def execute(args) -> int:
    from dataclasses import replace

    from scenarios.render import DEFAULT_STYLE, render_run

    style = DEFAULT_STYLE
    if args.width is not None:
        style = replace(style, view_width_m=args.width)
    writable_file(args.out)
    stats = render_run(args.run, args.out, at=args.at, fps=args.fps, progress=not args.quiet, style=style)
    if not args.quiet:
        w, h = stats.size
        print(f"wrote {stats.path} ({stats.frames} frame{'s' if stats.frames != 1 else ''}, {w}x{h} px, "
              f"{stats.seconds:.1f} s)")
    return 0
