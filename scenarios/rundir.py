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
    """Package versions and the metric code's version (scenarios.metrics.METRICS_VERSION)."""
    from .metrics import METRICS_VERSION

    from planners.diffusion.cards import shipped_versions  # noqa: PLC0415 - no torch: the cards are text

    out = {"metrics": str(METRICS_VERSION), "weights": shipped_versions()}
    for dist in ("sumo-bridge", "eclipse-sumo", "libsumo", "sumolib", "numpy", "torch"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def make_run_dir(out: str | Path, name: str, stamp: bool = True) -> Path:
    """Create OUT/<timestamp>-<name>/ (OUT/<name>/ without the stamp); an unwritable OUT is a user error."""
    out = Path(out)
    prefix = time.strftime("%Y%m%d-%H%M%S-") if stamp else ""
    try:
        out.mkdir(parents=True, exist_ok=True)
        for n in range(1000):
            run = out / (f"{prefix}{name}" + (f"-{n}" if n else ""))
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
