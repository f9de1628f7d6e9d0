"""The scene's nominal rollout: SUMO driving the whole scene, the ego included, for the scene's duration.

It depends on the scene only, never on a planner, and serves three uses: the progress metric's expert
(the ego's path), the stress adversary's selection (its first frame: the ego just inserted, before any
planner acted) and the non-reactive replay background (every vehicle's recorded poses). The batch
engine computes it once per scene key and hands it to every job of that scene.
"""
from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from networks.errors import UserError, warn
from networks.files import CORRUPT, expect, load_json, one_line
from sumo_bridge.runlog import RunLog
from sumo_bridge.states import VehicleStates

from .scene import EgoNotInserted, Scene, SceneWorld

ROLLOUT_VERSION = 2  # 2: runs end on the route's last edge, whatever its id (was the expert cache's version)
LOG_FILE, NO_EGO_FILE = "rollout.npz", "no-ego.json"
ROLLOUT_HINT = ""  # the batch driver removes and recomputes a corrupt rollout


@dataclass
class Rollout:
    """The nominal rollout's log, or why there is none (SUMO found no gap to insert the ego)."""

    log: RunLog | None
    reason: str | None = None

    def snapshot(self) -> VehicleStates:
        """Every vehicle on the first frame, as the session read it."""
        L = self.log
        cols = np.flatnonzero(np.isfinite(L.x[0]))
        return VehicleStates([str(v) for v in L.agent_ids[cols]], L.x[0, cols].copy(), L.y[0, cols].copy(),
                             L.heading[0, cols].copy(), L.speed[0, cols].copy(), L.accel[0, cols].copy(),
                             L.length[cols].copy(), L.width[cols].copy())

    def expert_path(self) -> np.ndarray:
        """[T, 2] box-centre positions of the SUMO-driven ego."""
        i = self.log.ego_index
        xy = np.stack([self.log.x[:, i], self.log.y[:, i]], axis=1)
        return xy[np.isfinite(xy).all(axis=1)]

    def save(self, directory: Path) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        if self.log is None:
            (directory / NO_EGO_FILE).write_text(json.dumps({"reason": self.reason}))
        else:
            self.log.save(directory / LOG_FILE)

    @classmethod
    def load(cls, directory: str | Path) -> "Rollout":
        """The saved rollout; a corrupt one is a UserError naming its file (callers may recompute it)."""
        directory = Path(directory)
        if (directory / NO_EGO_FILE).is_file():
            path = directory / NO_EGO_FILE
            doc = load_json(path, "scene rollout", ROLLOUT_HINT)
            expect(isinstance(doc, dict) and isinstance(doc.get("reason"), str), path, "scene rollout",
                   "has no reason string", ROLLOUT_HINT)
            return cls(None, doc["reason"])
        return cls(RunLog.load(directory / LOG_FILE, "scene rollout", ROLLOUT_HINT))

    @staticmethod
    def exists(directory: str | Path) -> bool:
        directory = Path(directory)
        return (directory / LOG_FILE).is_file() or (directory / NO_EGO_FILE).is_file()

    @classmethod
    def usable(cls, directory: str | Path) -> bool:
        """Whether a saved rollout is there and loads; a corrupt one is removed (with a warning line) so it
        is recomputed instead of failing every job of its scene."""
        if not cls.exists(directory):
            return False
        try:
            cls.load(directory)
            return True
        except UserError as err:
            warn(f"{err}; recomputing it")
            for name in (LOG_FILE, NO_EGO_FILE):  # only what a rollout writes: the directory is rebuilt
                (Path(directory) / name).unlink(missing_ok=True)
            return False


def sumo_rollout(scene: Scene, progress: bool = False) -> Rollout:
    """Run the scene with SUMO driving everyone (the ego too) for its duration (none where the network cannot
    host the scene: the stress job is skipped with why)."""
    from .closed_loop import RunSetup, drive

    if scene.unfit:
        return Rollout(None, scene.unfit)
    setup = RunSetup(SceneWorld(scene), planner=None, progress=progress, desc="sumo rollout")
    with tempfile.TemporaryDirectory() as tmp:
        try:
            return Rollout(drive(setup, work_dir=Path(tmp)).loop.log)
        except EgoNotInserted as err:  # no gap for the ego in this seed's traffic
            return Rollout(None, str(err))


def cached_expert_path(scene: Scene, progress: bool = False) -> np.ndarray:
    """The expert path for single runs (`sumo-bridge run`), cached on disk by the scene's content (Scene.key)."""
    from networks.cache import cache_root

    path = cache_root() / "experts" / f"{scene.key()}-v{ROLLOUT_VERSION}.npy"
    if path.is_file():
        xy = _cached_path(path)
        if xy is not None:
            return xy
    rollout = sumo_rollout(scene, progress)
    if rollout.log is None:
        raise RuntimeError(rollout.reason)
    xy = rollout.expert_path()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp_file = path.with_suffix(f".{os.getpid()}.tmp.npy")
    np.save(tmp_file, xy)
    os.replace(tmp_file, path)
    return xy


def _cached_path(path: Path) -> np.ndarray | None:
    """A cached [T, 2] expert path, or None for an unreadable or malformed entry, which is removed (it
    is only a cache: recomputing it beats failing the run after the simulation)."""
    try:
        xy = np.load(path, allow_pickle=False)
        if isinstance(xy, np.ndarray) and xy.ndim == 2 and xy.shape[1] == 2 and xy.dtype.kind == "f" \
                and np.isfinite(xy).all():
            return xy
        problem = "is not a [T, 2] array of finite floats"
    except CORRUPT as err:
        problem = f"is corrupt or truncated ({one_line(err)})"
    warn(f"expert cache entry {path} {problem}; recomputing it")
    path.unlink(missing_ok=True)
    return None
