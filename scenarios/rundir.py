"""The run directory of ARCHITECTURE: OUT/<run-id>/ with result.json, runlog.npz and fcd.xml."""
from __future__ import annotations

import json
import os
import time
from importlib import metadata
from pathlib import Path

from networks.errors import UserError

SCHEMA_VERSION = 1


def versions() -> dict[str, str]:
    out = {}
    for dist in ("sumo-bridge", "eclipse-sumo", "libsumo", "sumolib", "numpy", "torch"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def make_run_dir(out: str | Path, name: str) -> Path:
    """Create OUT/<timestamp>-<name>/; an unwritable OUT is a user error."""
    out = Path(out)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    try:
        out.mkdir(parents=True, exist_ok=True)
        for n in range(1000):
            run = out / (f"{stamp}-{name}" + (f"-{n}" if n else ""))
            try:
                run.mkdir()
                break
            except FileExistsError:
                continue
        probe = run / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as err:
        raise UserError(f"cannot write the output directory {out}: {err.strerror or err}")
    return run


def write_result(run: Path, result: dict) -> Path:
    path = run / "result.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"schema_version": SCHEMA_VERSION, **result}, indent=2, default=float))
    os.replace(tmp, path)
    return path
