"""Processes below a test's subprocess, read from /proc: to prove no worker outlives its driver."""
from __future__ import annotations

import os
import signal
import time
from pathlib import Path


def descendants(pid: int) -> set[int]:
    """Every live process below `pid` (workers are children of multiprocessing's forkserver)."""
    parents: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            parents[int(d.name)] = int(fields[1])
    out, frontier = set(), {pid}
    while frontier:
        frontier = {p for p, pp in parents.items() if pp in frontier} - out
        out |= frontier
    return out


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def assert_all_gone(pids: set[int], within_s: float = 15.0) -> None:
    deadline = time.monotonic() + within_s
    while any(alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = sorted(p for p in pids if alive(p))
    for p in left:
        os.kill(p, signal.SIGKILL)
    assert not left, f"processes outlived their driver: {left}"


MARK = "SUMO_BRIDGE_TEST_PROCESS_MARK"  # an environment variable every process below a marked one inherits


def marked_env(mark: str) -> dict[str, str]:
    """The test's environment with `mark` set: every process the command starts (workers, the forkserver,
    their children) carries it, even after its parent died and it was re-parented."""
    return {**os.environ, MARK: mark}


def marked(mark: str) -> set[int]:
    """Live processes (not zombies) whose environment carries `mark` (see marked_env)."""
    needle = f"{MARK}={mark}".encode()
    out = set()
    for d in Path("/proc").iterdir():
        if d.name.isdigit() and d.name != str(os.getpid()):
            try:
                if needle in (d / "environ").read_bytes().split(b"\0") and alive(int(d.name)):
                    out.add(int(d.name))
            except OSError:
                continue
    return out


def default_signals(*, ignore_sigint: bool = False):
    """A preexec_fn that gives the child SIGINT and SIGTERM their default dispositions (or SIGINT ignored).

    A process inherits ignored signals across exec, and a shell starts the background jobs of a script
    (`pytest &`, nohup, CI steps, job schedulers) with SIGINT ignored: without this, a test that interrupts its
    subprocess would depend on how pytest itself was started. ignore_sigint=True makes that case on purpose."""

    def reset() -> None:
        signal.signal(signal.SIGINT, signal.SIG_IGN if ignore_sigint else signal.SIG_DFL)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)

    return reset
