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

from sumo_bridge.engine import ClosedLoop, LoopConfig
from sumo_bridge.runlog import RunLog
from sumo_bridge.states import VehicleStates

from .scene import EGO_ID, Scene, insert_ego, start_session, write_demand

ROLLOUT_VERSION = 2  # 2: runs end on the route's last edge, whatever its id (was the expert cache's version)
LOG_FILE, NO_EGO_FILE = "rollout.npz", "no-ego.json"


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
        i = list(self.log.agent_ids).index(EGO_ID)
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
        directory = Path(directory)
        if (directory / NO_EGO_FILE).is_file():
            return cls(None, json.loads((directory / NO_EGO_FILE).read_text())["reason"])
        return cls(RunLog.load(directory / LOG_FILE))

    @staticmethod
    def exists(directory: str | Path) -> bool:
        directory = Path(directory)
        return (directory / LOG_FILE).is_file() or (directory / NO_EGO_FILE).is_file()


def nominal_rollout(scene: Scene, progress: bool = False) -> Rollout:
    """Run the scene with SUMO driving everyone (the ego too) for its duration."""
    with tempfile.TemporaryDirectory() as tmp:
        session = start_session(scene, write_demand(scene, Path(tmp) / "routes.rou.xml"))
        try:
            try:
                ego = insert_ego(session, scene, external=False)
            except RuntimeError as err:  # no gap for the ego in this seed's traffic
                return Rollout(None, str(err))
            loop = ClosedLoop(session, scene.lanemap, ego, None, None, scene.route_lanes, scene.route_edges,
                              LoopConfig(duration=scene.scenario.duration, progress=progress, desc="nominal"))
            return Rollout(loop.run().log)
        finally:
            session.close()


def cached_expert_path(scene: Scene, progress: bool = False) -> np.ndarray:
    """The expert path for single runs (`sumo-bridge run`), cached on disk by the scene's configuration."""
    from networks.cache import cache_root

    path = cache_root() / "experts" / f"{scene.scenario.key()}-v{ROLLOUT_VERSION}.npy"
    if path.is_file():
        return np.load(path)
    rollout = nominal_rollout(scene, progress)
    if rollout.log is None:
        raise RuntimeError(rollout.reason)
    xy = rollout.expert_path()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp_file = path.with_suffix(f".{os.getpid()}.tmp.npy")
    np.save(tmp_file, xy)
    os.replace(tmp_file, path)
    return xy
