"""The lifeline of a local Ray instance: when its driver is gone, nothing the instance started is left.

Ray ties its GCS and raylet to the driver that started them, and its workers exit once the raylet is gone,
but its per-node agents (the dashboard agent, the runtime-env agent) were seen to outlive a driver killed
with SIGKILL indefinitely: they log that the raylet is dead and hang on exit. So the Ray engine, when it
starts a local instance, marks the instance's processes with an environment variable (every process Ray
starts inherits it) and starts this guard beside it, holding the write end of the guard's stdin. When that
pipe closes - the engine shut Ray down, or the driver died, kill -9 included - the guard kills every process
that carries the mark, and exits once none is left.

Run by file path (`python ray_guard.py MARK`), so it starts without importing the project.
"""
from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

ENV = "SUMO_BRIDGE_RAY_INSTANCE"
SWEEP_S = 10.0  # how long the guard keeps killing marked processes (a raylet may still be starting workers)


def marked(mark: str) -> list[int]:
    """Live processes (not zombies, not this one) whose environment carries the mark."""
    needle = f"{ENV}={mark}".encode()
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            if needle in (d / "environ").read_bytes().split(b"\0") and \
                    (d / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z":
                out.append(int(d.name))
        except (OSError, IndexError):
            continue
    return out


def sweep(mark: str, within_s: float = SWEEP_S) -> None:
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        left = marked(mark)
        if not left:
            return
        for pid in left:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
        time.sleep(0.05)


def main(mark: str) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a terminal's Ctrl-C is the driver's; the pipe says when
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        while sys.stdin.buffer.read(4096):
            pass
    except OSError:
        pass
    sweep(mark)


if __name__ == "__main__":
    main(sys.argv[1])
