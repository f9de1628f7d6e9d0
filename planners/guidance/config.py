"""The [guidance] table: which sampler, which energies with which parameters (TOML, `--guidance FILE`).

    [guidance]
    sampler = "dps"            # none | dps | dapse
    rows = [1]                 # optional: rows the sampler moves (default: the energies' own rows)
    [guidance.dps]             # DPSConfig fields, on top of a preset (replan: the default, or single)
    lr = 0.3
    [guidance.dapse]           # DAPSEConfig fields, on top of a preset
    preset = "fast"
    [[guidance.energy]]
    type = "lane_change"       # target_speed | ttc | lane_change | braking | drivable_area | combined | collision
    weight = 1.0
    agent = 1                  # model row of the adversary (1..10; 0 is the ego)
    trigger_distance = 30.0

Every mistake (unknown sampler, energy or key, wrong type, malformed TOML) is a one-line UserError.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from networks.errors import UserError
from networks.files import load_toml

from .composition import Weighted
from .dapse import PRESETS, DAPSEConfig
from .dps import PRESETS as DPS_PRESETS
from .dps import DPSConfig
from .energies import TTC, Braking, CollisionAvoidance, DrivableArea, LaneChange, TargetSpeed, combined

SAMPLERS = ("none", "dps", "dapse")


def _rows(v):
    return (v,) if isinstance(v, int) else tuple(v)


ENERGIES: dict[str, tuple[Any, dict[str, Any]]] = {
    # name -> (constructor, {key: converter}); keys not listed are rejected
    "target_speed": (TargetSpeed, {"v_low": float, "v_high": float, "rows": _rows, "settle_s": float}),
    "ttc": (TTC, {"agent": int, "lead": int, "lt": float, "ld": float, "v_min": float, "form": str}),
    "lane_change": (LaneChange, {"agent": int, "trigger_distance": float, "always": bool, "ramp_s": float}),
    "braking": (Braking, {"agent": int, "decel": float, "v_min": float, "trigger_distance": float,
                          "keep_in_lane": float, "plan_dt": float, "always": bool, "hold": bool}),
    "drivable_area": (DrivableArea, {"rows": _rows, "circles": int}),
    "combined": (combined, {"agent": int, "order": str, "d_comb": float, "decel": float, "v_min": float,
                            "keep_in_lane": float, "ramp_s": float, "plan_dt": float, "hold": bool}),
    "collision": (CollisionAvoidance, {"margin": float, "agent": int}),
}
REQUIRED = {"target_speed": ("v_low", "v_high"), "ttc": ("agent",), "lane_change": ("agent",),
            "braking": ("agent",), "combined": ("agent",)}


@dataclass
class GuidanceSpec:
    sampler: str = "none"
    energy: Any = None  # a composition of energies, or None
    dps: DPSConfig = field(default_factory=DPSConfig)
    dapse: DAPSEConfig = field(default_factory=DAPSEConfig)
    rows: tuple[int, ...] | None = None


def build_energy(entry: dict, where: str):
    if not isinstance(entry, dict):
        raise UserError(f"{where}: each [[guidance.energy]] must be a table")
    kind = entry.get("type")
    if kind not in ENERGIES:
        raise UserError(f"{where}: unknown energy type {kind!r}; choose one of {', '.join(ENERGIES)}")
    ctor, keys = ENERGIES[kind]
    params = {}
    for k, v in entry.items():
        if k in ("type", "weight"):
            continue
        if k not in keys:
            raise UserError(f"{where}: energy {kind} has no parameter {k!r}; valid: {', '.join(keys)}")
        try:
            params[k] = keys[k](v)
        except (TypeError, ValueError):
            raise UserError(f"{where}: energy {kind} parameter {k} = {v!r} has the wrong type")
    missing = [k for k in REQUIRED.get(kind, ()) if k not in params]
    if missing:
        raise UserError(f"{where}: energy {kind} needs {', '.join(missing)}")
    try:
        weight = float(entry.get("weight", 1.0))
        return weight, ctor(**params)
    except (TypeError, ValueError) as err:
        raise UserError(f"{where}: energy {kind}: {err}")


def _dataclass_from(cls, table: dict, where: str, base: dict | None = None):
    fields = {f.name: f.type for f in dataclasses.fields(cls) if f.name != "r_t"}
    params = dict(base or {})
    for k, v in table.items():
        if k == "preset":
            continue
        if k not in fields:
            raise UserError(f"{where}: unknown key {k!r}; valid: {', '.join(fields)}")
        params[k] = v
    try:
        return cls(**params)
    except (TypeError, ValueError) as err:
        raise UserError(f"{where}: {err}")


def parse_guidance(doc: dict, where: str = "guidance") -> GuidanceSpec:
    """A GuidanceSpec from a parsed TOML document holding a [guidance] table."""
    g = doc.get("guidance")
    if not isinstance(g, dict):
        raise UserError(f"{where}: no [guidance] table")
    unknown = set(g) - {"sampler", "energy", "dps", "dapse", "rows"}
    if unknown:
        raise UserError(f"{where}: unknown key(s) in [guidance]: {', '.join(sorted(unknown))}")
    sampler = g.get("sampler", "dps")
    if sampler not in SAMPLERS:
        raise UserError(f"{where}: unknown sampler {sampler!r}; choose one of {', '.join(SAMPLERS)}")
    entries = g.get("energy", [])
    if isinstance(entries, dict):
        entries = [entries]
    terms = [build_energy(e, where) for e in entries]
    energy = Weighted(terms) if terms else None
    if sampler != "none" and energy is None:
        raise UserError(f"{where}: sampler {sampler} needs at least one [[guidance.energy]]")
    dps_t, dapse_t = g.get("dps", {}), g.get("dapse", {})
    for name, t in (("dps", dps_t), ("dapse", dapse_t)):
        if not isinstance(t, dict):
            raise UserError(f"{where}: [guidance.{name}] must be a table")
    dps_preset, preset = dps_t.get("preset", "replan"), dapse_t.get("preset", "default")
    if dps_preset not in DPS_PRESETS:
        raise UserError(f"{where}: unknown dps preset {dps_preset!r}; choose one of {', '.join(DPS_PRESETS)}")
    if preset not in PRESETS:
        raise UserError(f"{where}: unknown dapse preset {preset!r}; choose one of {', '.join(PRESETS)}")
    rows = g.get("rows")
    try:
        rows = None if rows is None else _rows(rows)
    except TypeError:
        raise UserError(f"{where}: rows must be an integer or a list of integers")
    return GuidanceSpec(sampler, energy,
                        _dataclass_from(DPSConfig, dps_t, f"{where} [guidance.dps]", DPS_PRESETS[dps_preset]),
                        _dataclass_from(DAPSEConfig, dapse_t, f"{where} [guidance.dapse]", PRESETS[preset]), rows)


def load_guidance(path: str | Path) -> GuidanceSpec:
    """`--guidance FILE`: a TOML file with a [guidance] table (a scenario file may hold one too)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"guidance file {path} does not exist")
    return parse_guidance(load_toml(path, "guidance file"), str(path))
