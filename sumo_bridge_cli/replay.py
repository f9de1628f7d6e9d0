"""`sumo-bridge replay`: watch a run again in sumo-gui, exactly as recorded (SUMO's fcd-replay device)."""
from __future__ import annotations

from .args import writable_dir


def add_parser(sub) -> None:
    p = sub.add_parser("replay", help="watch a run again in sumo-gui from its FCD output",
                       description="Write RUN/replay.sumocfg (SUMO's fcd-replay device on RUN/fcd.xml: every "
                                   "vehicle enters at its recorded time and place and follows its recorded "
                                   "trajectory) and print the sumo-gui command; --gui opens it.")
    p.add_argument("run", metavar="RUN", help="run directory (holds result.json, runlog.npz and fcd.xml)")
    p.add_argument("-o", "--out", default=None, metavar="DIR",
                   help="folder for the replay files (default: RUN itself)")
    p.add_argument("--gui", action="store_true", help="open the replay in sumo-gui now (needs a display)")
    p.add_argument("--check", action="store_true",
                   help="replay headless and compare every position with the recorded FCD")
    p.add_argument("--quiet", action="store_true", help="print only the command")
    p.set_defaults(func=execute)


def execute(args) -> int:
    from scenarios.replay import check_replay, launch, write_replay

    if args.out is not None:
        writable_dir(args.out)
    files = write_replay(args.run, args.out)
    if not args.quiet:
        print(f"replay config: {files.config}")
    print(files.shell_command())
    if args.check:
        res = check_replay(files, files.fcd)
        print(f"replayed {res.vehicles} vehicles, {res.records} records, max position error "
              f"{res.max_error_m:.3f} m" + (f"; missing: {', '.join(res.missing)}" if res.missing else ""))
        if res.missing:
            return 1
    if args.gui:
        return launch(files)
    return 0
