"""The progress metric's expert: SUMO itself driving the ego from the same start in the nominal scene.

A second rollout, cached on disk by the scene's configuration so it is computed once.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from networks.cache import cache_root
from sumo_bridge.engine import ClosedLoop, LoopConfig

from .scene import EGO_ID, Scene, insert_ego, start_session, write_demand

EXPERT_VERSION = 2  # 2: runs end on the route's last edge, whatever its id


def expert_path(scene: Scene, progress: bool = False) -> np.ndarray:
    """[T, 2] box-centre positions of the SUMO-driven ego (from the cache when available)."""
    key = f"{scene.scenario.key()}-v{EXPERT_VERSION}"
    path = cache_root() / "experts" / f"{key}.npy"
    if path.is_file():
        return np.load(path)
    with tempfile.TemporaryDirectory() as tmp:
        route_file = write_demand(scene, Path(tmp) / "routes.rou.xml")
        session = start_session(scene, route_file)
        try:
            ego = insert_ego(session, scene, external=False)
            loop = ClosedLoop(session, scene.lanemap, ego, None, None, scene.route_lanes, scene.route_edges,
                              LoopConfig(duration=scene.scenario.duration, progress=progress, desc="expert"))
            log = loop.run().log
        finally:
            session.close()
    i = list(log.agent_ids).index(EGO_ID)
    xy = np.stack([log.x[:, i], log.y[:, i]], axis=1)
    xy = xy[np.isfinite(xy).all(axis=1)]
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp_file = path.with_suffix(f".{os.getpid()}.tmp.npy")
    np.save(tmp_file, xy)
    os.replace(tmp_file, path)
    return xy
