"""Helpers shared by the render and replay tests: a short real run, and a copy dressed with an adversary."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from sumo_bridge.runlog import ROLE_ADVERSARY, RunLog


def make_run(out: Path, duration: float = 6.0) -> Path:
    from scenarios.scene_config import SceneConfig
    from scenarios.closed_loop import RunSetup, run
    from scenarios.scene import SceneWorld

    return run(RunSetup(SceneWorld.of(SceneConfig(duration=duration)), "idm", progress=False), out).run_dir


def with_adversary(run: Path, dst: Path, k: int) -> tuple[Path, int]:
    """Copy RUN, make the background vehicle nearest the ego at step k the adversary and add synthetic
    overlays (adversary plan, neighbour predictions, guidance path and speed) as extra runlog.npz keys."""
    shutil.copytree(run, dst)
    path = dst / "runlog.npz"
    log = RunLog.load(path)
    e = log.ego_index
    d = np.hypot(log.x[k] - log.x[k, e], log.y[k] - log.y[k, e])
    d[e] = np.inf
    d[~np.isfinite(d)] = np.inf
    a = int(np.argmin(d))
    log.role = log.role.copy()
    log.role[a] = ROLE_ADVERSARY
    T, H = log.num_steps, 41
    tau = 0.1 * np.arange(H)
    log.extras["adv_plan"] = np.stack([log.x[:, a, None] + np.nan_to_num(log.speed[:, a, None]) * tau,
                                       log.y[:, a, None] + np.zeros(H), np.zeros((T, H))], -1)
    others = [j for j in np.argsort(d)[1:3] if np.isfinite(d[j])]
    pred = np.full((T, len(others), H, 2), np.nan)
    for m, j in enumerate(others):
        pred[:, m, :, 0] = log.x[:, j, None] + np.nan_to_num(log.speed[:, j, None]) * tau
        pred[:, m, :, 1] = log.y[:, j, None]
    log.extras["neighbor_pred"] = pred
    log.extras["guide_path"] = np.stack([log.x[k, e] + np.linspace(-50, 150, 30), np.full(30, log.y[k, e])], -1)
    log.extras["guide_speed"] = np.maximum(0.0, np.nan_to_num(log.speed[:, a, None]) - 3.0 * tau)
    log.save(path)
    return dst, a
