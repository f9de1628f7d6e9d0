"""Traffic-model profiles: SUMO car-following models as vType attributes.

Swapping the profile around a fixed planner is one of the bench's main uses, so each profile is
a plain dict that ends up verbatim in the route file's <vType>.
"""
from __future__ import annotations

import math

from networks.errors import UserError

# nuPlan's reactive agents are IDM with these parameters (nuplan-devkit,
# nuplan/planning/script/config/simulation/observation/idm_agents_observation.yaml); the rest are SUMO defaults
# with a mild speed spread so traffic is not a platoon of clones.
_COMMON = {"length": "4.8", "width": "1.9", "speedFactor": "1.0", "speedDev": "0.1", "sigma": "0.0"}

PROFILES: dict[str, dict[str, str]] = {
    "idm": {"carFollowModel": "IDM", "accel": "1.0", "decel": "2.0", "emergencyDecel": "9.0", "tau": "1.5",
            "minGap": "1.0", "delta": "4"},
    "eidm": {"carFollowModel": "EIDM", "accel": "1.0", "decel": "2.0", "emergencyDecel": "9.0", "tau": "1.5",
             "minGap": "1.0"},
    "krauss": {"carFollowModel": "Krauss", "accel": "2.6", "decel": "4.5", "emergencyDecel": "9.0", "tau": "1.0",
               "minGap": "2.5", "sigma": "0.5"},
    "acc": {"carFollowModel": "ACC", "accel": "1.5", "decel": "3.0", "emergencyDecel": "9.0", "tau": "1.2",
            "minGap": "2.0"},
    "cacc": {"carFollowModel": "CACC", "accel": "1.5", "decel": "3.0", "emergencyDecel": "9.0", "tau": "1.0",
             "minGap": "2.0"},
    "w99": {"carFollowModel": "W99", "accel": "2.0", "decel": "3.5", "emergencyDecel": "9.0", "minGap": "2.0"},
    "wiedemann": {"carFollowModel": "Wiedemann", "accel": "2.0", "decel": "3.5", "emergencyDecel": "9.0",
                  "minGap": "2.0"},
}
DEFAULT_TRAFFIC_MODEL = "idm"

LANE_CHANGE_MODELS = ("lc2013", "sl2015")


def vtype_attributes(name: str, overrides: dict[str, str] | None = None) -> dict[str, str]:
    """The vType attributes of a profile; `overrides` (e.g. {"tau": "1.2"}) win."""
    key = name.lower()
    if key not in PROFILES:
        raise UserError(f"unknown traffic model {name!r}; choose one of: {', '.join(PROFILES)}")
    attrs = {**_COMMON, **PROFILES[key]}
    for attr, value in (overrides or {}).items():
        check_vtype_value(attr, value)
    attrs.update(overrides or {})
    return attrs


def check_vtype_value(attr: str, value) -> None:
    """A vType value SUMO can use: a number must be finite (SUMO hangs on tau = nan instead of refusing it)."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        return  # a distribution such as normc(1,0.1,0.2,2), or a name: SUMO checks those itself
    if not math.isfinite(number):
        raise UserError(f"vType parameter {attr} = {value!r} must be a finite number")


def check_lane_change_model(name: str) -> str:
    key = name.lower()
    if key not in LANE_CHANGE_MODELS:
        raise UserError(f"unknown lane-change model {name!r}; choose one of: {', '.join(LANE_CHANGE_MODELS)}")
    return key
