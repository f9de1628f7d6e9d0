"""The run log: everything a run did, as arrays. Metrics and renders are pure functions of it."""
from __future__ import annotations

import json
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from networks.files import NPZ_MAGIC, expect, expect_magic, reading

from .vehicle import VehicleParams

ROLE_EGO, ROLE_ADVERSARY, ROLE_BACKGROUND = 0, 1, 2
EXTRA = "extra."  # key prefix of optional recordings in runlog.npz


@dataclass
class RunLog:
    """States of every agent every step (box centres, world frame, NaN where an agent is absent).

    Shapes: T steps, N agents (every vehicle seen during the run, ghosts excluded), H plan points.
    Every plan (`ego_plan`, extras `adv_plan`) has one layout: the plan in force at step k as box-centre
    world x, y, heading at the step dt from t = 0 (row 0 is the vehicle's pose at step k), NaN beyond
    the plan's end.
    """

    dt: float
    t: np.ndarray  # [T] seconds since the start of the run
    agent_ids: np.ndarray  # [N] str
    role: np.ndarray  # [N] int8, ROLE_*
    length: np.ndarray  # [N] m
    width: np.ndarray  # [N] m
    x: np.ndarray  # [T, N] box centre
    y: np.ndarray  # [T, N]
    heading: np.ndarray  # [T, N] rad, 0 = east, counter-clockwise
    speed: np.ndarray  # [T, N] m/s
    accel: np.ndarray  # [T, N] m/s^2 (longitudinal)
    ego_plan: np.ndarray  # [T, H, 3] the ego's plan in force at each step (layout above; NaN: none)
    ego_steer: np.ndarray  # [T] front-wheel angle, rad
    ego_params: VehicleParams = field(default_factory=VehicleParams)
    events: list[dict] = field(default_factory=list)  # {"t": s, "kind": str, ...}, JSON-serialisable
    # optional recordings by name (adv_plan [T,H,3], neighbor_pred [T,M,H,2], guide_path, guide_speed,
    # signal_state [T,K] int8: the network's signalised links, networks.signals, ...)
    extras: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def ego_index(self) -> int:
        return int(np.flatnonzero(self.role == ROLE_EGO)[0])

    @property
    def num_steps(self) -> int:
        return len(self.t)

    def agent(self, i: int) -> dict[str, np.ndarray]:
        """One agent's time series."""
        return {k: getattr(self, k)[:, i] for k in ("x", "y", "heading", "speed", "accel")}

    def save(self, path: str | Path) -> None:
        arrays = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("ego_params", "events", "extras")}
        arrays.update({EXTRA + k: np.asarray(v) for k, v in self.extras.items()})
        arrays["dt"] = np.asarray(self.dt)
        arrays["ego_params"] = np.asarray(json.dumps(vars(self.ego_params)))
        arrays["events"] = np.asarray(json.dumps(self.events))
        np.savez_compressed(path, **arrays)

    @classmethod
    def load(cls, path: str | Path, what: str = "run log", hint: str = "re-run the scenario") -> "RunLog":
        """Read a saved log; a truncated, bit-flipped or incomplete file is a UserError naming it."""
        expect_magic(path, NPZ_MAGIC, what, "a NumPy .npz archive", hint)
        with reading(path, what, hint):
            with np.load(path, allow_pickle=False) as z:
                kw = {k: z[k] for k in z.files}
            missing = [f.name for f in fields(cls) if f.name not in kw and f.name != "extras"]
            expect(not missing, path, what, f"lacks {', '.join(missing)}", hint)
            kw["dt"] = float(kw["dt"])
            kw["ego_params"] = VehicleParams(**json.loads(str(kw["ego_params"])))
            kw["events"] = json.loads(str(kw["events"]))
            kw["extras"] = {k[len(EXTRA):]: kw.pop(k) for k in list(kw) if k.startswith(EXTRA)}
            log = cls(**kw)
        expect(log.shapes_agree(), path, what, "holds arrays of inconsistent shapes", hint)
        return log

    def shapes_agree(self) -> bool:
        """Whether the arrays have the layout of the class docstring (readers index them blindly)."""
        if self.t.ndim != 1 or self.agent_ids.ndim != 1:
            return False
        T, N = len(self.t), len(self.agent_ids)
        per_step = (self.x, self.y, self.heading, self.speed, self.accel)
        return (self.dt > 0
                and all(a.shape == (N,) for a in (self.role, self.length, self.width))
                and all(a.shape == (T, N) for a in per_step)
                and self.ego_plan.ndim == 3 and self.ego_plan.shape[0] == T and self.ego_steer.shape == (T,)
                and isinstance(self.events, list) and int((self.role == ROLE_EGO).sum()) == 1)
