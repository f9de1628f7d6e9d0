"""The [guidance] table: which sampler, which energies with which parameters (TOML, `--guidance FILE`).

    [guidance]
    sampler = "dps"            # none | dps | dapse
    rows = [1]                 # optional: rows the sampler moves (default: the energies' own rows)
    [guidance.dps]             # DPSConfig fields, on top of a preset (replan: the default, or single)
    lr = 0.3
    [guidance.dapse]           # DAPSEConfig fields, on top of a preset
    preset = "fast"
    [guidance.gate]            # optional: guide a plan only under a threat (planners/guidance/gate.py)
    threshold = 0.5            # the threat energy of the plan's unguided sample above which it is guided
    hold_s = 1.0               # keep guiding this long after the last threat
    [[guidance.gate.energy]]   # what measures the threat: energies as below, scored on the unguided sample
    type = "collision"
    agent = 0
    [[guidance.energy]]
    type = "lane_change"       # target_speed | speed_band | ttc | ttc_guard | headway | lane_change |
                               # braking | drivable_area | combined | collision | crossing | own_lane
    weight = 1.0
    agent = 1                  # model row of the adversary (1..10; 0 is the ego)
    trigger_distance = 30.0

Every mistake (unknown sampler, energy or key, wrong type, malformed TOML) is a one-line UserError.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from networks.bounds import Bound
from networks.errors import UserError
from networks.files import load_toml

from .composition import Weighted
from .dapse import PRESETS, DAPSEConfig
from .dps import PRESETS as DPS_PRESETS
from .dps import DPSConfig
from .gate import Gate
from .named import guidance_path
from .energies import TTC, Braking, CollisionAvoidance, CrossingTime, DrivableArea, OwnLane, HeadwayGuard, LaneChange, SpeedBand, TargetSpeed, TTCGuard, combined

SAMPLERS = ("none", "dps", "dapse")


ROW = Bound(0, 63, integer=True)  # a model row (0 = the ego); the planner checks it against its model's rows


def _row(v) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise TypeError("not a number")
    if ROW.problem(v) is not None:
        raise ValueError(f"must be a model row, {ROW.describe()}")
    return int(v)


def _rows(v) -> tuple[int, ...]:
    return (_row(v),) if not isinstance(v, (list, tuple)) else tuple(_row(r) for r in v)


def _real(v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise TypeError("not a number")
    if not math.isfinite(v):
        raise ValueError("must be a finite number")
    return float(v)


def _nonneg(v) -> float:
    v = _real(v)
    if v < 0:
        raise ValueError("must be >= 0")
    return v


def _flag(v) -> bool:
    if not isinstance(v, bool):
        raise TypeError("not true or false")
    return v


def _count(v) -> int:
    if Bound(1, 64, integer=True).problem(v) is not None:
        raise ValueError("must be an integer >= 1 and <= 64")
    return int(v)


ENERGIES: dict[str, tuple[Any, dict[str, Any]]] = {
    # name -> (constructor, {key: converter}); keys not listed are rejected
    "target_speed": (TargetSpeed, {"v_low": _real, "v_high": _real, "rows": _rows, "settle_s": _real}),
    "ttc": (TTC, {"agent": _row, "lead": _row, "lt": _real, "ld": _real, "v_min": _real, "form": str}),
    "lane_change": (LaneChange, {"agent": _row, "trigger_distance": _real, "always": _flag, "ramp_s": _real}),
    "braking": (Braking, {"agent": _row, "decel": _real, "v_min": _real, "trigger_distance": _real,
                          "keep_in_lane": _real, "plan_dt": _real, "always": _flag, "hold": _flag,
                          "jerk": _nonneg, "drop": _nonneg}),
    "drivable_area": (DrivableArea, {"rows": _rows, "circles": _count}),
    "combined": (combined, {"agent": _row, "order": str, "d_comb": _real, "decel": _real, "v_min": _real,
                            "keep_in_lane": _real, "ramp_s": _real, "plan_dt": _real, "hold": _flag,
                            "jerk": _nonneg, "drop": _nonneg}),
    "collision": (CollisionAvoidance, {"margin": _real, "agent": _row, "lateral": _flag}),
    "ttc_guard": (TTCGuard, {"lead": _row, "lt": _real, "ld": _real, "v_min": _real, "lateral": _flag}),
    "headway": (HeadwayGuard, {"d0": _real, "time_gap": _real, "lat_margin": _real, "cv_s": _real}),
    "speed_band": (SpeedBand, {"factor": _real, "half": _real, "margin": _real, "settle_s": _real, "rows": _rows}),
    "crossing": (CrossingTime, {"agent": _row, "lead": _row, "scale": _real, "v_min": _real}),
    "own_lane": (OwnLane, {"agent": _row, "ramp_s": _real}),
}
REQUIRED = {"target_speed": ("v_low", "v_high"), "ttc": ("agent",), "lane_change": ("agent",),
            "braking": ("agent",), "combined": ("agent",), "crossing": ("agent",), "own_lane": ("agent",)}


@dataclass
class GuidanceSpec:
    sampler: str = "none"
    energy: Any = None  # a composition of energies, or None
    dps: DPSConfig = field(default_factory=DPSConfig)
    dapse: DAPSEConfig = field(default_factory=DAPSEConfig)
    rows: tuple[int, ...] | None = None
    gate: Gate | None = None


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
        except (TypeError, ValueError) as err:
            why = str(err) if str(err).startswith("must") else "has the wrong type"
            raise UserError(f"{where}: energy {kind} parameter {k} = {v!r} {why}") from None
    missing = [k for k in REQUIRED.get(kind, ()) if k not in params]
    if missing:
        raise UserError(f"{where}: energy {kind} needs {', '.join(missing)}")
    try:
        weight = _real(entry.get("weight", 1.0))
    except (TypeError, ValueError):
        raise UserError(f"{where}: energy {kind} weight = {entry.get('weight')!r} must be a finite number") from None
    try:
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
        if isinstance(v, float) and not math.isfinite(v):
            raise UserError(f"{where}: {k} = {v!r} must be a finite number")
        params[k] = v
    try:
        return cls(**params)
    except (TypeError, ValueError) as err:
        raise UserError(f"{where}: {err}")


def parse_gate(table: Any, where: str) -> Gate:
    """[guidance.gate]: its own energies (any type, as [[guidance.energy]]) and when a plan counts as threatened."""
    where = f"{where} [guidance.gate]"
    if not isinstance(table, dict):
        raise UserError(f"{where} must be a table")
    unknown = set(table) - {"threshold", "hold_s", "energy"}
    if unknown:
        raise UserError(f"{where}: unknown key(s) {', '.join(sorted(unknown))}; valid: threshold, hold_s, energy")
    if "threshold" not in table:
        raise UserError(f"{where} needs threshold (the threat energy above which a plan is guided)")
    values = {}
    for key in ("threshold", "hold_s"):
        if key in table:
            try:
                values[key] = _real(table[key])
            except (TypeError, ValueError):
                raise UserError(f"{where}: {key} = {table[key]!r} must be a finite number") from None
            if values[key] < 0:
                raise UserError(f"{where}: {key} = {table[key]!r} must be >= 0")
    entries = table.get("energy", [])
    entries = [entries] if isinstance(entries, dict) else entries
    if not isinstance(entries, list) or not entries:
        raise UserError(f"{where} needs at least one [[guidance.gate.energy]] (what measures the threat)")
    return Gate(Weighted([build_energy(e, where) for e in entries]), **values)


def parse_guidance(doc: dict, where: str = "guidance") -> GuidanceSpec:
    """A GuidanceSpec from a parsed TOML document holding a [guidance] table."""
    g = doc.get("guidance")
    if not isinstance(g, dict):
        raise UserError(f"{where}: no [guidance] table")
    unknown = set(g) - {"sampler", "energy", "dps", "dapse", "rows", "gate"}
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
    except (TypeError, ValueError):
        raise UserError(f"{where}: rows = {rows!r} must be a model row or a list of them, each "
                        f"{ROW.describe()}") from None
    gate = None if "gate" not in g else parse_gate(g["gate"], where)
    return GuidanceSpec(sampler, energy,
                        _dataclass_from(DPSConfig, dps_t, f"{where} [guidance.dps]", DPS_PRESETS[dps_preset]),
                        _dataclass_from(DAPSEConfig, dapse_t, f"{where} [guidance.dapse]", PRESETS[preset]), rows,
                        gate)


def load_guidance(path: str | Path) -> GuidanceSpec:
    """`--guidance FILE` or a preset's name: a TOML file with a [guidance] table (a scenario file may hold one)."""
    path = guidance_path(path)
    return parse_guidance(load_toml(path, "guidance file"), str(path))
