"""Command-line plumbing shared by the subcommands: one-line usage errors, checked numbers, writable outputs."""
from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path
from typing import Callable

from networks.bounds import Bound
from networks.errors import UserError


class Parser(argparse.ArgumentParser):
    """argparse with the project's error contract: one line on stderr, exit code 2 (no usage dump)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog.split()[0]}: error: {message} (see {self.prog} --help)\n")


def number(bound: Bound) -> Callable[[str], int | float]:
    """An argparse `type` that refuses nan, inf and values outside `bound`; argparse names the flag."""

    def parse(text: str) -> int | float:
        try:
            return bound.parse(text)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err)) from None

    parse.__name__ = "integer" if bound.integer else "number"
    return parse


ROUTES_HELP = ("your own SUMO demand as the background instead of the generated one: route files, comma-separated, or a "
               ".sumocfg (its route-files); its vehicles keep their own vTypes, so --density, --flow and "
               "--traffic-model then apply to nothing")


def demand(routes: str | None, networks: list[str]) -> str | None:
    """The route files of `--routes` (checked, absolute, comma-joined); without it, those of the one `--network`
    that is a .sumocfg naming route-files (a SUMO scenario brings its demand); else None (generated demand)."""
    from networks.sumocfg import check_routes, is_sumocfg, read_sumocfg

    if routes is not None:
        return check_routes(routes)
    if len(networks) == 1 and is_sumocfg(networks[0]) and read_sumocfg(networks[0]).routes:
        return check_routes(networks[0], "--network")
    return None


CLOCK_FLAGS = ("begin", "warmup", "ego", "ego_route")


def add_clock_flags(p, ego_default: str) -> None:
    """--begin, --warmup, --ego and --ego-route: a SUMO scenario's clock and an ego taken from its demand."""
    from scenarios.scene_config import SCENE_BOUNDS as B

    p.add_argument("--begin", type=number(B["begin"]), default=None, metavar="S",
                   help="SUMO's clock at the start, inside your demand's time window (default: the .sumocfg's "
                        "<time><begin>, else 0)")
    p.add_argument("--warmup", type=number(B["warmup"]), default=None, metavar="S",
                   help="seconds of your demand before the ego enters (default, with your own demand: until the "
                        "number of vehicles in the network settles, at most 300 s; else 0)")
    p.add_argument("--ego", default=None, metavar="VEH_ID",
                   help="take over this vehicle of your demand at its departure (its route, its vType's size); "
                        f"`auto`: one with a long and busy route, named in result.json ({ego_default})")
    p.add_argument("--ego-route", default=None, metavar="FROM,TO",
                   help="a new ego on the fastest path from edge FROM to edge TO, as SUMO routes a trip")


def scenario_clock(args, networks: list[str], routes: str | None, auto_ego: bool) -> dict:
    """The scene fields of a SUMO scenario: the one --network .sumocfg's begin (or --begin), its additional
    files and step length (another than the bridge's is refused), the warm-up (None: automatic, with your own
    demand, where the ego is taken from it or routed) and the ego (`auto_ego`: taken from the demand where the
    configuration brings it)."""
    from networks.sumocfg import check_step_length, is_sumocfg, read_sumocfg
    from scenarios.scene_config import AUTO_EGO

    fields: dict = {}
    cfg = read_sumocfg(networks[0], "--network") if len(networks) == 1 and is_sumocfg(networks[0]) else None
    if cfg is not None:
        check_step_length(cfg)
        if cfg.additional:
            fields["additional"] = ",".join(str(f) for f in cfg.additional)
    if args.begin is not None:
        if routes is None:
            raise UserError("--begin: moves the clock of your own demand (a .sumocfg or --routes); the generated "
                            "traffic starts at 0")
        if cfg is not None and cfg.end is not None and args.begin >= cfg.end:
            raise UserError(f"--begin {args.begin:g}: the configuration {cfg.path.name} ends at {cfg.end:g} s")
        fields["begin"] = float(args.begin)
    elif cfg is not None and cfg.begin is not None and routes is not None:
        fields["begin"] = cfg.begin
    if args.warmup is not None:
        fields["warmup"] = float(args.warmup)
    elif routes is not None and cfg is not None and (auto_ego or args.ego is not None or args.ego_route):
        fields["warmup"] = None  # until the vehicle count settles (a stress scene's own ego: the scene's warm-up)
    if args.ego is not None and args.ego_route is not None:
        raise UserError("--ego and --ego-route: give one (a vehicle of the demand, or a new ego routed FROM,TO)")
    if args.ego is not None:
        if routes is None:
            raise UserError(f"--ego {args.ego}: takes over a vehicle of your own demand; give --routes or a "
                            ".sumocfg with route-files")
        if args.warmup is not None and args.ego != AUTO_EGO:
            raise UserError(f"--warmup with --ego {args.ego}: the ego enters when that vehicle departs; leave "
                            "--warmup out, or move the clock with --begin")
        fields["ego"] = args.ego
    elif args.ego_route is not None:
        ends = [e.strip() for e in args.ego_route.split(",")]
        if len(ends) != 2 or not all(ends):
            raise UserError(f"--ego-route {args.ego_route!r}: expected FROM,TO (two edge ids)")
        fields["ego_route"] = ends
    elif auto_ego and cfg is not None and args.routes is None and routes is not None:
        fields["ego"] = AUTO_EGO
    return fields


def writable_dir(path: str | Path, flag: str = "-o") -> Path:
    """`path` as a directory we can write into (made if missing), checked before any work starts."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UserError(f"{flag} {p}: cannot write the output directory: it is an existing file")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UserError(f"{flag} {p}: cannot write the output directory ({err.strerror or err})") from None
    _probe(p, flag)
    return p


def _probe(directory: Path, flag: str) -> None:
    """Write and remove a scratch file: the only check that also holds for root and read-only mounts."""
    try:
        with tempfile.NamedTemporaryFile(dir=directory, prefix=".sumo-bridge-probe-"):
            pass
    except OSError as err:
        raise UserError(f"{flag} {directory}: cannot write the output directory ({err.strerror or err})") from None


def writable_file(path: str | Path, flag: str = "-o") -> Path:
    """`path` as a file we can create or replace; its directory is made if missing. Nothing is written."""
    p = Path(path)
    if p.is_dir():
        raise UserError(f"{flag} {p}: cannot write the file: it is a directory")
    writable_dir(p.parent if str(p.parent) else Path("."), flag)
    if p.exists() and not os.access(p, os.W_OK):
        raise UserError(f"{flag} {p}: cannot write the file (permission denied)")
    return p


STOP_SIGNALS = ("SIGINT", "SIGTERM")  # what stops a command: a terminal's Ctrl-C, a scheduler's or kill's default
_stopped_by: list[int] = []  # the stop signals that arrived during this command, in order
_at_exit: list[bool] = []


def install_signal_handlers() -> None:
    """SIGINT and SIGTERM end a command the same way: KeyboardInterrupt in the main thread, so workers are
    stopped, what is stored is kept and the same command resumes; the exit code says which (`exit_code`).
    The process exits only once its child processes are gone (`end_child_processes`, at exit).

    Both handlers are installed whatever the process inherited. A shell starts the background jobs of a
    script (`cmd &`, nohup, many CI runners and job schedulers) with SIGINT ignored, and Python keeps an
    inherited SIG_IGN: such a batch would never see a SIGINT and would run to its end. Every command here
    can be stopped and resumed, so an inherited SIG_IGN is not honoured; to keep a command out of reach of
    a terminal's Ctrl-C, start it in its own session (setsid) instead."""
    import atexit
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return
    _stopped_by.clear()
    if not _at_exit:
        atexit.register(end_child_processes)
        _at_exit.append(True)

    def _interrupt(signum, frame):
        _stopped_by.append(signum)
        raise KeyboardInterrupt

    for name in STOP_SIGNALS:
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), _interrupt)


def exit_code() -> tuple[int, str]:
    """(exit code, stderr line) of a command ended by KeyboardInterrupt: 143 after SIGTERM (128 + its number,
    as shells report a process SIGTERM ended), else 130 (Ctrl-C, SIGINT)."""
    import signal

    if _stopped_by and _stopped_by[0] == getattr(signal, "SIGTERM", None):
        return 128 + int(signal.SIGTERM), "sumo-bridge: terminated"
    return 130, "sumo-bridge: interrupted"


def end_child_processes(timeout_s: float = 10.0) -> None:
    """Wait for every child process (killing any left after `timeout_s`), multiprocessing's forkserver and
    resource tracker included: left alone they outlive the command by the time their interpreters take to shut
    down, and whoever waits for the command would find its processes still running. Another Ctrl-C kills
    what is left at once."""
    import multiprocessing as mp
    import os
    import signal
    import sys
    import time

    if "multiprocessing" not in sys.modules:
        return
    servers = [getattr(sys.modules.get(f"multiprocessing.{name}"), attr, None)
               for name, attr in (("forkserver", "_forkserver"), ("resource_tracker", "_resource_tracker"))]
    servers = [s for s in servers if s is not None]  # the tracker last: the forkserver and workers hold its pipe
    children = mp.active_children()
    try:
        deadline = time.monotonic() + timeout_s
        for child in children:
            child.join(max(0.0, deadline - time.monotonic()))
        for child in children:
            if child.is_alive():
                child.kill()
                child.join(1.0)
        for server in servers:
            if getattr(server, "_forkserver_pid", getattr(server, "_pid", None)) is not None:
                try:
                    server._stop()  # closes the server's alive pipe and waits for it to exit (CPython 3.8+)
                except (OSError, AttributeError):  # gone already, or another Python's internals
                    pass
    except KeyboardInterrupt:
        for child in children:
            if child.is_alive():
                child.kill()
        for server in servers:
            pid = getattr(server, "_forkserver_pid", getattr(server, "_pid", None))
            if pid is not None:
                try:
                    os.kill(pid, signal.SIGKILL)
                except OSError:
                    pass
