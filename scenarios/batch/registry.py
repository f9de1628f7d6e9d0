"""Scenario kinds a grid can name. "nominal" for now; adversarial scenarios register here later.

A kind says which grid factors it takes (with their defaults, so every run's configuration is
complete before it is hashed) and how to run one configuration in a worker process.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from .values import check_number, fail

# run(params, traffic, net_path, planner, out) -> (run directory, result dict)
RunFn = Callable[[dict, dict, Path, str, Path], tuple[Path, dict]]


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


def _run_nominal(params: dict, traffic: dict, net_path: Path, planner: str, out: Path) -> tuple[Path, dict]:
    from scenarios.nominal import NominalScenario
    from scenarios.runner import run_nominal

    scn = NominalScenario(network=str(net_path), traffic_model=traffic["model"],
                          model_overrides=dict(traffic["overrides"]), **params)
    outcome = run_nominal(scn, planner=planner, out=out, progress=False)
    return outcome.run_dir, outcome.result


def _lane_change(where: str, value: Any) -> None:
    from sumo_bridge.traffic_models import LANE_CHANGE_MODELS

    if str(value).lower() not in LANE_CHANGE_MODELS:
        raise fail(where, f"unknown lane-change model {value!r}; choose one of: {', '.join(LANE_CHANGE_MODELS)}")


def _positive(where: str, v: Any) -> None:
    check_number(where, v, 0.0, strict=True)


def _non_negative(where: str, v: Any) -> None:
    check_number(where, v, 0.0)


def _optional_non_negative(where: str, v: Any) -> None:
    if v != "none":  # TOML has no null: "none" keeps the scenario default of None
        check_number(where, v, 0.0)


def _seed(where: str, v: Any) -> None:
    check_number(where, v, 0.0, integer=True)


def _nominal_kind() -> ScenarioKind:
    from scenarios.nominal import NominalScenario

    d = {f.name: (f.default if f.default is not dataclasses.MISSING else None)
         for f in dataclasses.fields(NominalScenario)}
    return ScenarioKind("nominal", {
        "lane_change": Param(d["lane_change"], _lane_change),
        "duration": Param(float(d["duration"]), _positive),
        "seed": Param(d["seed"], _seed, integer=True),
        "density": Param(float(d["density"]), _non_negative),
        "flow": Param(d["flow"], _optional_non_negative),
        "ego_start": Param(float(d["ego_start"]), _non_negative),
        "ego_lane": Param(d["ego_lane"], _seed, integer=True),
        "ego_speed": Param(d["ego_speed"], _optional_non_negative),
    }, _run_nominal)


SCENARIOS: dict[str, Callable[[], ScenarioKind]] = {"nominal": _nominal_kind}


def scenario_kind(name: str, where: str = "scenarios") -> ScenarioKind:
    if name not in SCENARIOS:
        raise fail(where, f"unknown scenario {name!r}; choose one of: {', '.join(SCENARIOS)}")
    return SCENARIOS[name]()


def normalise(kind: ScenarioKind, params: dict) -> dict:
    """Every parameter of the kind, defaults filled in, numbers in one canonical type."""
    out = {}
    for name, p in kind.params.items():
        v = params.get(name, p.default)
        if v == "none":
            v = None
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            v = int(v) if p.integer else float(v)
        if name == "lane_change":
            v = str(v).lower()
        out[name] = v
    return out
