"""Locate and run SUMO's command-line tools (netconvert, netgenerate).

The PyPI ``eclipse-sumo`` wheel ships the binaries inside the ``sumo`` package, so users need
neither a system install nor SUMO_HOME; a system install or SUMO_HOME still works as a fallback.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

from networks.errors import UserError

STDERR_TAIL_LINES = 20


class SumoToolError(RuntimeError):
    """A SUMO tool exited non-zero; the message carries the command and the tail of its stderr."""


def sumo_home() -> Path | None:
    """SUMO_HOME of the pip package if importable, else the environment's."""
    try:
        import sumo  # noqa: PLC0415 - optional, only the pip wheel provides it

        return Path(sumo.SUMO_HOME)
    except (ImportError, AttributeError):
        env = os.environ.get("SUMO_HOME")
        return Path(env) if env else None


def find_tool(name: str) -> str:
    """Absolute path of a SUMO binary: the pip wheel first, then $SUMO_HOME/bin, then PATH."""
    exe = name + (".exe" if os.name == "nt" else "")
    homes = [sumo_home()]
    if os.environ.get("SUMO_HOME"):
        homes.append(Path(os.environ["SUMO_HOME"]))
    for home in homes:
        if home is not None and (home / "bin" / exe).is_file():
            return str(home / "bin" / exe)
    found = shutil.which(name)
    if found:
        return found
    raise UserError(f"SUMO tool '{name}' not found; install it with `pip install eclipse-sumo` or set SUMO_HOME")


def tool_env() -> dict[str, str]:
    """Environment for the tools: SUMO_HOME set so they find their data files (schemas, typemaps)."""
    env = dict(os.environ)
    home = sumo_home()
    if home is not None and "SUMO_HOME" not in env:
        env["SUMO_HOME"] = str(home)
    return env


def run_tool(name: str, args: list[str], cwd: Path | None = None, timeout: float = 600.0) -> str:
    """Run a SUMO tool and return its stdout; raise SumoToolError with the stderr tail on failure."""
    cmd = [find_tool(name), *args]
    try:
        proc = subprocess.run(
            cmd, cwd=cwd, env=tool_env(), capture_output=True, text=True, timeout=timeout, check=False
        )
    except subprocess.TimeoutExpired as exc:
        raise SumoToolError(f"{name} timed out after {timeout:.0f} s: {' '.join(cmd)}") from exc
    if proc.returncode != 0:
        tail = "\n".join((proc.stderr or proc.stdout).strip().splitlines()[-STDERR_TAIL_LINES:])
        raise SumoToolError(f"{name} failed (exit {proc.returncode}): {' '.join(cmd)}\n{tail}")
    return proc.stdout
