"""Scenario kinds a grid can name: "nominal", and every stress scene (library name, glob or scene file).

A kind says which grid factors it takes (with their defaults, so every run's configuration is complete
before it is hashed) and how to run one job in a worker process. A stress kind's defaults are its scene
file's own values: a factor the grid leaves out keeps them. Every job of every kind gets its scene's
nominal rollout (scenarios.rollout), computed once per scene key by the engine.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from .values import fail

NOMINAL = "nominal"
STRESS_TIMEOUT = (120.0, 20.0)  # a stress job: two runs, one of them with the guided adversary
NOMINAL_TIMEOUT = (60.0, 10.0)  # s + s per simulated s


@dataclass
class JobOutcome:
    """What a kind's run leaves: its directory (moved into the batch by the worker) and its store row."""

    run_dir: Path
    summary: dict
    versions: dict
    status: str = "done"  # or "skipped" (a stress scene without a candidate)


# run(params, traffic, net_path, planner, out, rollout, guidance file[, plan_timeout=s, adversary_timeout=s])
#   -> JobOutcome (a nominal job has no adversary)
RunFn = Callable[..., JobOutcome]


@dataclass(frozen=True)
class Param:
    """A scenario parameter a grid may vary: its default and how a level is checked."""

    default: Any
    check: Callable[[str, Any], None]
    integer: bool = False


@dataclass(frozen=True)
class ScenarioKind:
    name: str
    params: dict[str, Param]
    run: RunFn
    stress: Any = None  # the StressScenario behind a stress kind (None: nominal)
    timeout: tuple[float, float] = NOMINAL_TIMEOUT

    def default_network(self) -> str | None:
        """The network a grid without `networks` uses for this kind (None: the project default)."""
        return self.stress.scene.network if self.stress is not None else None

    def default_traffic(self) -> tuple[str, dict] | None:
        return (self.stress.scene.traffic_model, dict(self.stress.scene.model_overrides)) if self.stress else None


def scene_of(params: dict, traffic: dict, net_path: Path):
    """The SceneConfig of a job: its network, traffic and scene parameters (the rest default)."""
    from scenarios.scene_config import SceneConfig

    return SceneConfig(network=str(net_path), traffic_model=traffic["model"],
                           model_overrides=dict(traffic["overrides"]), **params)


def scene_params(params: dict) -> dict:
    """Every scene field a rollout depends on, defaults filled in: the scene key is computed over this."""
    from scenarios.scene_config import SceneConfig

    from scenarios.scene_config import UNSET_OMITTED

    skip = {"network", "traffic_model", "model_overrides", *UNSET_OMITTED}
    d = {f.name: f.default for f in dataclasses.fields(SceneConfig) if f.name not in skip}
    return {**d, **params}


def _run_plain(params: dict, traffic: dict, net_path: Path, planner: str, out: Path, rollout,
                 guidance: str | None, plan_timeout: float | None = None) -> JobOutcome:
    from scenarios.closed_loop import RunSetup, run
    from scenarios.scene import SceneWorld

    from .task import summarise

    if rollout.log is None:  # the same seed's traffic leaves the ego no gap in this run either
        raise RuntimeError(rollout.reason)
    limit = {} if plan_timeout is None else {"plan_timeout": plan_timeout}
    world = SceneWorld.of(scene_of(params, traffic, net_path), rollout)
    outcome = run(RunSetup(world, planner, guidance, progress=False, **limit), out)
    return JobOutcome(outcome.run_dir, summarise(outcome.result), outcome.result.get("versions", {}))


def _run_stress(scn) -> RunFn:
    def run(params: dict, traffic: dict, net_path: Path, planner: str, out: Path, rollout,
            guidance: str | None, plan_timeout: float | None = None,
            adversary_timeout: float | None = None) -> JobOutcome:
        from scenarios.rundir import versions
        from scenarios.stress.table import stress_summary
        from scenarios.stress.runner import run_scene

        job = dataclasses.replace(scn, scene=scene_of(params, traffic, net_path))
        out.mkdir(parents=True, exist_ok=True)
        limit = {k: v for k, v in (("plan_timeout", plan_timeout), ("adversary_timeout", adversary_timeout))
                 if v is not None}
        record = run_scene(job, planner, out, rollout=rollout, guidance=guidance, **limit)
        (out / "record.json").write_text(json.dumps(record, indent=1, default=float))
        return JobOutcome(out, stress_summary(record), record.get("versions") or versions(),
                          "skipped" if "skipped" in record else "done")

    return run


def _lane_change(where: str, value: Any) -> None:
    from sumo_bridge.traffic_models import LANE_CHANGE_MODELS

    if str(value).lower() not in LANE_CHANGE_MODELS:
        raise fail(where, f"unknown lane-change model {value!r}; choose one of: {', '.join(LANE_CHANGE_MODELS)}")


def _bounded(key: str) -> Callable[[str, Any], None]:
    """A level of scene field `key` within scenarios.scene_config.SCENE_BOUNDS ("none" keeps an optional default:
    TOML has no null)."""
    from scenarios.scene_config import SCENE_BOUNDS

    bound = SCENE_BOUNDS[key]

    def check(where: str, v: Any) -> None:
        if v == "none" and key in OPTIONAL or v == "auto" and key == "warmup":
            return
        why = bound.problem(v)
        if why is not None:
            raise fail(where, f"{v!r} {why}")

    return check


OPTIONAL = ("flow", "ego_speed")


def _params(scene) -> dict[str, Param]:
    """The factors a scene takes, its own values as defaults (the fields added later only where the scene sets
    them, so the jobs of scenes that do not keep their hashes)."""
    from scenarios.scene_config import UNSET_OMITTED

    later = {k: Param(getattr(scene, k), _unchecked) for k in UNSET_OMITTED if getattr(scene, k) is not None}
    return {**later,
        "lane_change": Param(scene.lane_change, _lane_change),
        "duration": Param(float(scene.duration), _bounded("duration")),
        "seed": Param(scene.seed, _bounded("seed"), integer=True),
        "density": Param(float(scene.density), _bounded("density")),
        "flow": Param(scene.flow, _bounded("flow")),
        "ego_start": Param(float(scene.ego_start), _bounded("ego_start")),
        "ego_lane": Param(scene.ego_lane, _bounded("ego_lane"), integer=True),
        "ego_speed": Param(scene.ego_speed, _bounded("ego_speed")),
    }


def _unchecked(where: str, v: Any) -> None:
    """A scene file's own value, checked when the file was read (grids set `routes` through grid.py)."""


STRESS_ONLY = {"warmup": _bounded("warmup"), "side_traffic": _bounded("side_traffic")}  # scene fields only stress files set


def nominal_kind() -> ScenarioKind:
    from scenarios.scene_config import SceneConfig

    return ScenarioKind(NOMINAL, _params(SceneConfig()), _run_plain)


def stress_kind(scn) -> ScenarioKind:
    """A stress scene as a kind: its name, its scene's values as the defaults of every factor."""
    params = _params(scn.scene)
    params.update({k: Param(float(getattr(scn.scene, k)), check) for k, check in STRESS_ONLY.items()})
    return ScenarioKind(scn.name, params, _run_stress(scn), scn, STRESS_TIMEOUT)


def factor_names() -> set[str]:
    """Every scenario factor some kind takes."""
    return set(nominal_kind().params) | set(STRESS_ONLY)


def scenario_kinds(names: list[str], base_dir: Path, where: str = "scenarios") -> list[ScenarioKind]:
    """Grid `scenarios` levels -> kinds: "nominal", stress library names, kinds, globs and scene files
    (relative to the grid file); each scene once, two different scenes under one name refused."""
    kinds: dict[str, ScenarioKind] = {}
    for i, name in enumerate(names):
        found = [nominal_kind()] if name == NOMINAL else [stress_kind(s) for s in _stress(name, base_dir, where, i)]
        for kind in found:
            old = kinds.get(kind.name)
            if old is not None and old.stress is not None and old.stress.source != kind.stress.source:
                raise fail(where, f"two scene files are named {kind.name!r}: {old.stress.source} and "
                                  f"{kind.stress.source}; give one a different name")
            kinds.setdefault(kind.name, kind)
    return list(kinds.values())


def _stress(name: str, base_dir: Path, where: str, i: int) -> list:
    from networks.errors import UserError
    from scenarios.stress.spec import resolve_scenarios

    try:
        return resolve_scenarios([name], base=base_dir)
    except UserError as err:
        hint = f"; or {NOMINAL!r}" if str(err).startswith("unknown stress scenario") else ""
        raise fail(f"{where}[{i}]", f"{err}{hint}") from None


def kind_of(stress: dict | None) -> ScenarioKind:
    """The kind a worker runs: nominal, or the stress scene the task carries (scene files need not exist there)."""
    if stress is None:
        return nominal_kind()
    from scenarios.stress.spec import StressScenario

    return stress_kind(StressScenario.from_dict(stress))


def normalise(kind: ScenarioKind, params: dict) -> dict:
    """Every parameter of the kind, defaults filled in, numbers in one canonical type."""
    out = {}
    for name, p in kind.params.items():
        v = params.get(name, p.default)
        if v == "none" or v == "auto" and name == "warmup":  # warmup "auto": until the vehicle count settles
            v = None
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            v = int(v) if p.integer else float(v)
        if name == "lane_change":
            v = str(v).lower()
        out[name] = v
    return out
