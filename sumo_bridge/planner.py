"""The Planner protocol: the bridge calls planners through it and never imports a concrete one."""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from networks.lanemap import LaneMap

from .observation import Observation, ObservationConfig
from .trajectory import Trajectory
from .vehicle import VehicleParams

PLAN_HORIZON_S = 8.0
DEFAULT_PLAN_TIMEOUT_S = 30.0  # wall-clock budget of one reset() or plan() (sumo_bridge.guard)
ROLE_EGO, ROLE_ADVERSARY = "ego", "adversary"  # the model-driven roles of a run
_ROLE_STREAMS = {ROLE_ADVERSARY: 1}


def role_seed(seed: int, role: str) -> int:
    """The seed of `role`'s own random stream in a run of seed `seed`.

    One run seed feeds every model in it; without a stream per role the ego and its adversary, when they are
    the same model, would draw identical initial noise and so be coupled. The ego keeps the run's seed (a
    run without an adversary is unchanged by there being roles); every other role draws from numpy's
    SeedSequence spawned on (seed, role), statistically independent of the ego's and of each other.
    """
    if role == ROLE_EGO:
        return int(seed)
    if role not in _ROLE_STREAMS:
        raise ValueError(f"unknown planner role {role!r}; known: {ROLE_EGO}, {', '.join(_ROLE_STREAMS)}")
    sequence = np.random.SeedSequence(int(seed), spawn_key=(_ROLE_STREAMS[role],))
    return int(sequence.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))  # < 2^63: any generator takes it


class RunAbort(BaseException):
    """Exceptions that stop the run, never a planner fault (the batch engine's soft timeout subclasses it).

    The planner guard re-raises these (and KeyboardInterrupt) instead of turning them into a fallback.
    """


class PlannerLost(Exception):
    """Raised by a planner that can answer no more (the process serving it is gone): the guard records one
    fault and gives the fallback for the rest of the run without calling it again."""


@dataclass
class PlannerContext:
    """What a planner may know about its run, given once before the first plan."""

    net_path: Path
    lanemap: LaneMap
    route_edges: list[str]
    route_lanes: np.ndarray  # lane indices (LaneMap) of every lane on the route, junction lanes included
    dt: float
    vehicle: VehicleParams
    seed: int  # the run's seed until for_role gives each model its own stream
    role: str = "run"

    def for_role(self, role: str) -> "PlannerContext":
        """This context for the planner that drives `role`, with that role's own seed (role_seed)."""
        if self.role != "run":
            raise ValueError(f"for_role({role!r}) on a context already for {self.role!r}: derive from the run's")
        return replace(self, seed=role_seed(self.seed, role), role=role)


@runtime_checkable
class Planner(Protocol):
    """What the bridge calls. Two optional members, read only when present:

    - `observation_config: ObservationConfig` - the sizes the planner's model was trained with (the
      observation builder uses them instead of the defaults);
    - `neighbor_predictions: np.ndarray | None` - [M, H, >=2] ego-frame positions the last plan predicted
      for the observation's neighbours, recorded in the run log as `neighbor_pred`.

    A guarded planner's optional `close()` is called once the run ends, from the bridge's thread (a call
    past its budget may still be running in the planner's): it frees what the planner holds (a connection).
    """

    def reset(self, context: PlannerContext) -> None:
        """Called once per run before the first plan."""

    def plan(self, observation: Observation) -> Trajectory:
        """Return the rear-axle trajectory from now on (8 s at 0.1 s in the ego frame by default)."""


def planner_observation_config(planner: object, default: ObservationConfig) -> ObservationConfig:
    """The planner's own observation sizes (its optional `observation_config`), else `default`."""
    config = getattr(planner, "observation_config", None)
    return config if isinstance(config, ObservationConfig) else default


def plan_points(dt: float, horizon: float = PLAN_HORIZON_S) -> int:
    """Points of a plan recorded at the step `dt` over `horizon`, t = 0 included."""
    return int(round(horizon / dt)) + 1


def braking_fallback(speed: float, decel: float = 4.0, dt: float = 0.1, horizon: float = PLAN_HORIZON_S) -> Trajectory:
    """Straight-ahead braking to a stop, in the ego frame: what the bridge drives when a planner fails."""
    t = np.arange(1, int(round(horizon / dt)) + 1) * dt
    t = np.concatenate([[0.0], t])
    v = np.maximum(speed - decel * t, 0.0)
    t_stop = speed / decel
    x = np.where(t < t_stop, speed * t - 0.5 * decel * t ** 2, 0.5 * speed * t_stop)
    return Trajectory(t=t, x=x, y=np.zeros_like(t), heading=np.zeros_like(t), frame="ego", speed=v)
