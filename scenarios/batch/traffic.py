"""Traffic-model factor levels: a profile name, or a profile with vType parameter overrides.

`{model = "idm", tau = [1.0, 1.5]}` is two levels, ``idm(tau=1.0)`` and ``idm(tau=1.5)``. Override
names are checked against SUMO's vType attributes so a typo fails when the grid is read instead of
being silently ignored or failing every run.
"""
from __future__ import annotations

import difflib
from dataclasses import dataclass
from typing import Any

from networks.errors import UserError
from sumo_bridge.traffic_models import PROFILES, check_vtype_value

from .values import expand, fail

# SUMO vType attributes a sweep may reasonably touch: car following (all models) and lane changing.
VTYPE_ATTRIBUTES = frozenset("""
accel decel emergencyDecel apparentDecel tau minGap delta sigma sigmaStep stepping speedFactor speedDev
actionStepLength adaptFactor adaptTime tpreview tPersDrive treaction tPersEstimate ccoolness sigmaleader
sigmagap sigmaerror jerkmax epsilonacc taccmax Mflatness Mbegin useVehDynamics maxvehpreview
cc1 cc2 cc3 cc4 cc5 cc6 cc7 cc8 cc9 security estimation collisionMinGapFactor maxSpeed desiredMaxSpeed
length width speedTable
lcStrategic lcCooperative lcSpeedGain lcKeepRight lcOvertakeRight lcOpposite lcLookaheadLeft
lcSpeedGainRight lcSpeedGainLookahead lcOvertakeDeltaSpeedFactor lcCooperativeRoundabout
lcCooperativeSpeed lcAssertive lcImpatience lcTimeToImpatience lcAccelLat lcMaxSpeedLatStanding
lcMaxSpeedLatFactor lcMaxDistLatStanding lcSublane lcPushy lcPushyGap lcLaneDiscipline lcSigma
lcKeepRightAcceptanceTime lcStrategicLookahead minGapLat maxSpeedLat latAlignment
""".split())


@dataclass(frozen=True)
class TrafficSpec:
    """One traffic-model level: a profile plus the overrides the grid set."""

    model: str
    overrides: tuple[tuple[str, Any], ...] = ()

    @property
    def label(self) -> str:
        if not self.overrides:
            return self.model
        return f"{self.model}(" + ",".join(f"{k}={v}" for k, v in self.overrides) + ")"

    def vtype_overrides(self) -> dict[str, str]:
        """As SceneConfig.model_overrides wants them: attribute -> string."""
        return {k: _text(v) for k, v in self.overrides}

    def factors(self) -> dict[str, Any]:
        return {"traffic_model": self.label, "tm.model": self.model, **{f"tm.{k}": v for k, v in self.overrides}}


def _text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value) if isinstance(value, float) else str(value)


def parse_traffic_models(raw: Any) -> list[TrafficSpec]:
    where = "traffic_models"
    items = raw if isinstance(raw, list) else [raw]
    if not items:
        raise fail(where, "is empty; give at least one traffic model")
    out: list[TrafficSpec] = []
    for i, item in enumerate(items):
        w = f"{where}[{i}]"
        if isinstance(item, str):
            out.append(TrafficSpec(_model(w, item)))
        elif isinstance(item, dict):
            out.extend(_parse_table(w, item))
        else:
            raise fail(w, f"{item!r} must be a model name or a table {{model = ..., <vType attribute> = ...}}")
    return list(dict.fromkeys(out))


def _model(where: str, name: Any) -> str:
    key = str(name).lower()
    if key not in PROFILES:
        raise fail(where, f"unknown traffic model {name!r}; choose one of: {', '.join(PROFILES)}")
    return key


def _parse_table(where: str, table: dict) -> list[TrafficSpec]:
    if "model" not in table:
        raise fail(where, "a traffic-model table needs model = <name>")
    model = _model(where, table["model"])
    levels: list[tuple[str, list]] = []
    for key, value in table.items():
        if key == "model":
            continue
        if key not in VTYPE_ATTRIBUTES:
            close = difflib.get_close_matches(key, VTYPE_ATTRIBUTES, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise fail(where, f"unknown vType parameter {key!r}{hint}")
        values = expand(f"{where}.{key}", value)
        for v in values:
            try:
                check_vtype_value(key, v)
            except UserError as err:
                raise fail(where, str(err)) from None
        levels.append((key, values))
    combos: list[tuple[tuple[str, Any], ...]] = [()]
    for key, values in levels:
        combos = [c + ((key, v),) for c in combos for v in values]
    return [TrafficSpec(model, c) for c in combos]
