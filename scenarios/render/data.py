"""What a render reads from a run directory: the run log, the network, the result and optional overlays.

Overlays are arrays that the engine may record next to the run log (by these names, in runlog.npz or as
RunLog attributes); each is drawn when present, so the renderer is ready before the adversary is.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from networks.errors import UserError
from networks.lanemap import LaneMap
from sumo_bridge.runlog import ROLE_ADVERSARY, RunLog

OVERLAYS: dict[str, str] = {
    "adv_plan": "[T, H, 3] the adversary's guided trajectory: world x, y, heading (NaN: none)",
    "neighbor_pred": "[T, M, H, 2] predicted world positions of neighbours (NaN-padded)",
    "guide_path": "[T, P, 2] or [P, 2] guidance target path, e.g. the ego lane centreline for a cut-in",
    "guide_speed": "[T, H] guidance target speed profile over the horizon, e.g. lead braking (m/s)",
}


@dataclass
class RunView:
    """One run, ready to draw."""

    run_dir: Path
    log: RunLog
    lanemap: LaneMap
    result: dict
    overlays: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def adversary_index(self) -> int | None:
        idx = np.flatnonzero(self.log.role == ROLE_ADVERSARY)
        return int(idx[0]) if len(idx) else None

    @property
    def t0(self) -> float:
        return float(self.log.t[0])

    @property
    def t_end(self) -> float:
        return float(self.log.t[-1])

    def frame_at(self, seconds: float) -> int:
        """Index of the step nearest `seconds` (run time); outside the run is a user error."""
        tol = 0.5 * self.log.dt
        if not (self.t0 - tol <= seconds <= self.t_end + tol):
            raise UserError(f"--at {seconds:g} s is outside the run ({self.t0:g} to {self.t_end:g} s)")
        return int(np.argmin(np.abs(self.log.t - seconds)))


def check_run_dir(run_dir: str | Path) -> Path:
    """The run directory as a Path; a path that is not one is a user error naming what is missing."""
    path = Path(run_dir)
    if not path.is_dir():
        raise UserError(f"not a run directory: {path} does not exist or is not a directory")
    for name in ("result.json", "runlog.npz"):
        if not (path / name).is_file():
            raise UserError(f"not a run directory: {path} has no {name}")
    return path


def read_result(run_dir: Path) -> dict:
    try:
        return json.loads((run_dir / "result.json").read_text())
    except (OSError, ValueError) as err:
        raise UserError(f"cannot read {run_dir / 'result.json'}: {err}") from err


def read_log(npz: Path) -> tuple[RunLog, dict[str, np.ndarray]]:
    """(the run log, the overlays among its optional recordings)."""
    log = RunLog.load(npz)
    out = {n: np.asarray(log.extras[n], float) for n in OVERLAYS if n in log.extras}
    return log, {k: v for k, v in out.items() if v.size}


def load_run(run_dir: str | Path) -> RunView:
    """Read everything a render needs; bad or incomplete run directories are user errors."""
    path = check_run_dir(run_dir)
    result = read_result(path)
    net = result.get("config", {}).get("net_path")
    if not net:
        raise UserError(f"{path / 'result.json'} names no network (config.net_path)")
    try:
        log, overlays = read_log(path / "runlog.npz")
    except (OSError, ValueError, KeyError, TypeError, EOFError) as err:
        raise UserError(f"cannot read {path / 'runlog.npz'}: {err}") from err
    if log.num_steps == 0:
        raise UserError(f"{path} holds an empty run log")
    return RunView(path, log, LaneMap.from_net(net), result, overlays)
