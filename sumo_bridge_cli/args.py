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


def install_signal_handlers() -> None:
    """SIGTERM ends a command like Ctrl-C does: workers stopped, what is stored kept, exit 130."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return

    def _interrupt(signum, frame):
        raise KeyboardInterrupt

    if hasattr(signal, "SIGTERM"):
        signal.signal(signal.SIGTERM, _interrupt)
