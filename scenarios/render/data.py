"""What a render reads from a run directory: the run log, the network, the result and optional overlays.

Overlays are arrays that the engine may record next to the run log (by these names, in runlog.npz or as
RunLog attributes); each is drawn when present, so the renderer is ready before the adversary is.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from networks.errors import UserError
from networks.files import expect, load_json, reading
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


RESULT_HINT = "re-run the scenario"
# the parts of result.json that renders and replays read, with the types they read them as
RESULT_TYPES: dict[tuple[str, ...], tuple[type, ...]] = {
    ("config",): (dict,), ("config", "net_path"): (str,), ("config", "planner"): (str,),
    ("config", "step_length"): (int, float), ("metrics",): (dict,), ("metrics", "score"): (int, float),
    ("metrics", "multipliers"): (dict,), ("metrics", "weighted"): (dict,), ("metrics", "min_ttc"): (int, float),
    ("metrics", "collisions"): (list,), ("metrics", "metrics"): (dict,), ("metrics", "metrics", "ttc"): (dict,),
    ("metrics", "metrics", "ttc", "min_ttc_frame"): (int,),
}


def _result_problem(result: object) -> str | None:
    """What in a parsed result.json has the wrong type (None: nothing); absent or null keys are fine."""
    if not isinstance(result, dict):
        return f"holds a JSON {type(result).__name__}, not an object"
    for keys, types in RESULT_TYPES.items():
        parent = result
        for k in keys[:-1]:
            parent = parent.get(k) or {}
        value = parent.get(keys[-1])
        if value is not None and (isinstance(value, bool) or not isinstance(value, types)):
            return f"has {'.'.join(keys)} of the wrong type ({type(value).__name__})"
    m = result.get("metrics") or {}
    frames = [c.get("frame") if isinstance(c, dict) else "" for c in m.get("collisions") or []]
    numbers = [v for d in ("multipliers", "weighted") for v in (m.get(d) or {}).values()]
    if not all(f is None or type(f) is int for f in frames) or not all(type(v) in (int, float) for v in numbers):
        return "has metrics of the wrong types"
    return None


def read_result(run_dir: Path) -> dict:
    """result.json, checked to have the types its readers use; bad JSON or types are a UserError naming it."""
    path = run_dir / "result.json"
    result = load_json(path, "run result", RESULT_HINT)
    problem = _result_problem(result)
    expect(problem is None, path, "run result", problem or "", RESULT_HINT)
    return {**result, "config": result.get("config") or {}}  # readers do result.get("config", {}).get(...)


def run_network(result: dict, result_path: Path) -> Path:
    """The SUMO network a run drove on (result.json's config.net_path): named, and still there."""
    config = result.get("config")
    net = config.get("net_path") if isinstance(config, dict) else None
    if not isinstance(net, str) or not net.strip():
        said = "is empty" if isinstance(net, str) else "is missing" if net is None else f"is {net!r}, not a path"
        raise UserError(f"run result {result_path} has no network path (config.net_path {said}); "
                        "re-run the scene to get a run that names its network")
    path = Path(net)
    if not path.is_file():
        raise UserError(f"the run's network {path} is gone (it lives in the network cache); re-run to rebuild it")
    return path


def read_log(npz: Path) -> tuple[RunLog, dict[str, np.ndarray]]:
    """(the run log, the overlays among its optional recordings)."""
    log = RunLog.load(npz)
    with reading(npz, "run log", RESULT_HINT):  # an overlay of strings or objects is as bad as a bit flip
        out = {n: np.asarray(log.extras[n], float) for n in OVERLAYS if n in log.extras}
    return log, {k: v for k, v in out.items() if v.size}


def load_run(run_dir: str | Path) -> RunView:
    """Read everything a render needs; bad or incomplete run directories are user errors."""
    path = check_run_dir(run_dir)
    result = read_result(path)
    net = run_network(result, path / "result.json")
    log, overlays = read_log(path / "runlog.npz")
    if log.num_steps == 0:
        raise UserError(f"{path} holds an empty run log")
    return RunView(path, log, LaneMap.from_net(net), result, overlays)
