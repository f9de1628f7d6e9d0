"""Stress scenario files (TOML): a nominal scene, how its adversary is chosen, and the guidance that drives it.

    name = "cut-in-straight"         # optional, default: the file's stem
    description = "..."
    background = "reactive"          # reactive (SUMO traffic model) | replay (a recorded nominal run)
    [scene]                          # scenarios.scene_config.SceneConfig fields
    network = "highway-3lane"
    duration = 15.0
    [adversary]                      # AdversaryRule fields
    rule = "cut_in"                  # cut_in | lead_brake | combined | intersection
    [guidance]                       # planners.guidance.config format, steering the adversary
    sampler = "dps"
    [[guidance.energy]]
    type = "lane_change"

The adversary is always model row 1 (the controller puts it first among the neighbours) and the ego row 0,
so energies default to agent = 1 / rows = [1] and any other row is refused. Everything is checked while
the file is read, so a bad scenario fails with one line before SUMO starts.
"""
from __future__ import annotations

import copy
import dataclasses
import fnmatch
import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from networks.errors import UserError
from networks.files import load_toml
from networks.presets import NET_SUFFIXES, PRESETS
from planners.guidance.config import ENERGIES, GuidanceSpec, parse_guidance
from scenarios.scene_config import SCENE_BOUNDS, SceneConfig
from sumo_bridge.session import SessionConfig
from sumo_bridge.traffic_models import check_lane_change_model, vtype_attributes

RULES = ("cut_in", "lead_brake", "combined", "intersection")
BACKGROUNDS = ("reactive", "replay")  # reactive: SUMO traffic model; replay: a recorded nominal run (non-reactive)
DECODERS = ("dit", "ssds")
DEFAULT_SET = ("cut-in-straight", "lead-brake-straight", "combined-straight", "intersection-grid")
TOP_LEVEL = ("name", "description", "background", "scene", "adversary", "guidance")
GUIDANCE_KEYS = ("sampler", "energy", "dps", "dapse", "rows")
ADVERSARY_ROW = 1
STEP_S = SessionConfig.step_length  # the simulation step: replan_every counts these
LIBRARY_PACKAGE = "scenarios.stress.library"

# SceneConfig field -> value kind (checked by _typed); TOML has no null, so optional fields are left out
SCENE_KEYS: dict[str, str] = {
    "network": "str", "traffic_model": "str", "lane_change": "str", "duration": "float", "seed": "int",
    "density": "float", "flow": "float", "ego_start": "float", "ego_lane": "int", "ego_speed": "float",
    "model_overrides": "table", "side_traffic": "float", "warmup": "float",
    "routes": "path", "route": "edges", "ego_before_merge": "float", "ego_green_after": "float",
    "begin": "float", "additional": "path", "ego": "str", "ego_route": "edges",
}


# fields added after jobs were first stored: left out of a job's identity at their default, so stored jobs keep
# their hashes (a resumed batch finds them)
NEW_DEFAULTS = {"hand_over_s": 0.0}


@dataclass(frozen=True)
class AdversaryRule:
    """Which vehicle becomes the adversary, when, and which model drives it."""

    rule: str                # one of RULES
    ahead: float = 40.0      # cut_in/combined: window ahead of the ego (m, along its lane)
    behind: float = 15.0     # ... and behind it
    room: float = 0.0        # cut_in/combined: bumper gap (m) the candidate needs to the next car in the ego lane ahead of it
    min_gap: float = 8.0     # lead_brake: leader gap range, m
    max_gap: float = 60.0
    horizon: float = 8.0     # intersection: both reach the crossing within this many s
    replan_every: int = 2    # simulation steps (0.1 s) between adversary plans
    decoder: str = "dit"     # dit | ssds (the shipped weights of that decoder)
    weights: str = ""        # optional checkpoint path overriding the shipped weights
    lane_bound: bool = False  # its plans driven along its own lane path (lane_bound.py: the intersection kind)
    hand_over_s: float = 0.0  # s over which each new plan fades in from the one in force (planners/diffusion/stitch.py)


@dataclass(frozen=True)
class StressScenario:
    """One library entry; `guidance` stays a raw table because parsed energies keep trigger state per run."""

    name: str
    kind: str                # == adversary.rule, the table groups by it
    description: str
    scene: SceneConfig = field(hash=False)  # scenarios.scene_config.SceneConfig
    background: str  # one of BACKGROUNDS
    adversary: AdversaryRule
    guidance: dict = field(hash=False)  # the raw [guidance] table, adversary rows filled in
    source: str  # the file it came from

    def with_seed(self, seed: int) -> StressScenario:
        return self._with_scene(seed=int(seed))

    def with_duration(self, duration: float) -> StressScenario:
        SCENE_BOUNDS["duration"].check("duration", duration)
        return self._with_scene(duration=float(duration))

    def _with_scene(self, **changes) -> StressScenario:
        scene = dataclasses.replace(self.scene, model_overrides=dict(self.scene.model_overrides), **changes)
        return dataclasses.replace(self, scene=scene, guidance=copy.deepcopy(self.guidance))

    def to_dict(self) -> dict:
        return {"name": self.name, "kind": self.kind, "description": self.description,
                "scene": self.scene.to_dict(), "background": self.background,
                "adversary": dataclasses.asdict(self.adversary), "guidance": copy.deepcopy(self.guidance),
                "source": self.source}

    @classmethod
    def from_dict(cls, d: dict) -> StressScenario:
        """The inverse of to_dict (a task carries its scene this way to workers that lack the file)."""
        return cls(d["name"], d["kind"], d["description"], SceneConfig(**d["scene"]), d["background"],
                   AdversaryRule(**d["adversary"]), copy.deepcopy(d["guidance"]), d["source"])

    def identity(self) -> dict:
        """What defines the stress part of a job (the scene's fields are the job's own factors): not the
        file's bytes, place or description; custom adversary weights count by their content elsewhere."""
        return {"name": self.name, "kind": self.kind, "background": self.background,
                "adversary": {k: v for k, v in {**dataclasses.asdict(self.adversary), "weights": ""}.items()
                              if k not in NEW_DEFAULTS or v != NEW_DEFAULTS[k]},
                "guidance": copy.deepcopy(self.guidance)}

    def guidance_spec(self) -> GuidanceSpec:
        """A fresh parse: energies latch triggers and stages, so every run needs its own."""
        return parse_guidance({"guidance": copy.deepcopy(self.guidance)}, f"{self.source} [guidance]")


# ---------------------------------------------------------------- values

def _typed(value: Any, kind: str, where: str, key: str) -> Any:
    """`value` as `kind` (str, float, int, bool, table) or a UserError naming where it came from."""
    ok = {"str": isinstance(value, str),
          "float": isinstance(value, (int, float)) and not isinstance(value, bool),
          "int": isinstance(value, int) and not isinstance(value, bool), "bool": isinstance(value, bool),
          "table": isinstance(value, dict), "path": isinstance(value, str),
          "edges": isinstance(value, list) and bool(value) and all(isinstance(v, str) and v for v in value)}[kind]
    if not ok:
        words = {"str": "a string", "float": "a number", "int": "an integer", "bool": "true or false",
                 "table": "a table", "path": "a file path", "edges": 'a list of edge ids (route = ["e1", "e2"])'}
        raise UserError(f"{where}: {key} = {value!r} must be {words[kind]}")
    if kind == "float":
        if not math.isfinite(value):
            raise UserError(f"{where}: {key} = {value!r} must be finite")
        return float(value)
    return value


def _require(ok: bool, where: str, message: str) -> None:
    if not ok:
        raise UserError(f"{where}: {message}")


def _known(table: dict, valid, where: str) -> None:
    for key in table:
        if key not in valid:
            raise UserError(f"{where}: unknown key {key!r}; valid: {', '.join(valid)}")


def _table(doc: dict, key: str, where: str) -> dict:
    value = doc.get(key, {})
    _require(isinstance(value, dict), where, f"[{key}] must be a table")
    return value


def _local_path(text: str, base: Path) -> Path:
    path = Path(text).expanduser()
    return (path if path.is_absolute() else base / path).resolve()


# ---------------------------------------------------------------- tables

def check_network(text: str, base: Path, where: str) -> str:
    """A preset name, a .net.xml / .osm / .xodr / .sumocfg path or MAP.gpkg@X,Y,R, checked without building (an
    import converts when the scene is prepared); paths made absolute (networks.reference)."""
    from networks.reference import NetworkRef  # noqa: PLC0415

    try:
        return str(NetworkRef.parse(text, base))
    except UserError as err:
        raise UserError(f"{where}: {err}") from None


def parse_scene(table: dict, base: Path, where: str) -> SceneConfig:
    _known(table, SCENE_KEYS, where)
    values = {k: _typed(v, SCENE_KEYS[k], where, k) for k, v in table.items()}
    scene = SceneConfig(**values)
    scene.network = check_network(scene.network, base, where)
    if scene.routes is not None:
        from networks.sumocfg import check_routes  # noqa: PLC0415

        scene.routes = check_routes(scene.routes, f"{where} routes", base)
    if scene.additional is not None:
        files = [_local_path(t.strip(), base) for t in scene.additional.split(",") if t.strip()]
        for f in files:
            _require(f.is_file(), where, f"additional file {f} does not exist")
        scene.additional = ",".join(str(f) for f in files)
    _require(scene.ego_route is None or len(scene.ego_route) == 2, where, "ego_route = [FROM, TO]: two edge ids")
    scene.check(where)
    overrides = {}
    for k, v in scene.model_overrides.items():
        _require(isinstance(v, (str, int, float)) and not isinstance(v, bool), where,
                 f"model_overrides.{k} = {v!r} must be a string or a number")
        overrides[k] = str(v)
    scene.model_overrides = overrides
    try:
        vtype_attributes(scene.traffic_model, overrides)
        check_lane_change_model(scene.lane_change)
    except UserError as err:
        raise UserError(f"{where}: {err}") from None
    return scene


def parse_adversary(table: dict, base: Path, where: str) -> AdversaryRule:
    kinds = {f.name: f.type for f in dataclasses.fields(AdversaryRule)}  # "str", "float", "int", "bool"
    _known(table, kinds, where)
    _require("rule" in table, where, f"needs rule = one of {', '.join(RULES)}")
    values = {k: _typed(v, kinds[k], where, k) for k, v in table.items()}
    _require(values["rule"] in RULES, where, f"unknown rule {values['rule']!r}; choose one of {', '.join(RULES)}")
    if values.get("weights"):
        path = _local_path(values["weights"], base)
        _require(path.is_file(), where, f"weights file not found: {path}")
        values["weights"] = str(path)
    a = AdversaryRule(**values)
    for key in ("ahead", "behind", "room", "min_gap"):
        _require(getattr(a, key) >= 0, where, f"{key} = {getattr(a, key)} must be >= 0")
    _require(a.min_gap <= a.max_gap, where, f"min_gap = {a.min_gap} is larger than max_gap = {a.max_gap}")
    _require(a.horizon > 0, where, f"horizon = {a.horizon} must be > 0 s")
    _require(a.replan_every >= 1, where, f"replan_every = {a.replan_every} must be >= 1 step")
    _require(0.0 <= a.hand_over_s <= 8.0, where, f"hand_over_s = {a.hand_over_s} must be within 0..8 s (the plan's horizon)")
    _require(a.decoder in DECODERS, where, f"unknown decoder {a.decoder!r}; choose one of {', '.join(DECODERS)}")
    return a


def _adversary_row(entry: dict, key: str, where: str) -> None:
    """Default the energy's agent / rows to the adversary row; refuse any other."""
    kind = entry.get("type")
    value = entry.setdefault(key, ADVERSARY_ROW if key == "agent" else [ADVERSARY_ROW])
    rows = [value] if not isinstance(value, list) else value
    if rows != [ADVERSARY_ROW] or any(isinstance(r, bool) for r in rows):
        raise UserError(f"{where}: energy {kind} has {key} = {value!r}, but scenario guidance steers the "
                        f"adversary, model row {ADVERSARY_ROW} (0 is the ego); drop the key or set it to 1")


def _plan_dt(entry: dict, adv: AdversaryRule, where: str) -> None:
    """Braking lowers its latched target speed by decel * plan_dt per plan: plan_dt must be the replan period."""
    period = round(adv.replan_every * STEP_S, 6)
    kind = entry.get("type")
    value = entry.setdefault("plan_dt", period)
    _require(isinstance(value, (int, float)) and abs(float(value) - period) < 1e-9, where,
             f"energy {kind} plan_dt = {value!r} disagrees with [adversary] replan_every = {adv.replan_every} "
             f"({period:g} s); drop plan_dt")


def normalise_guidance(table: Any, adv: AdversaryRule, where: str) -> dict:
    """The [guidance] table with the adversary rows filled in, checked by parsing it once."""
    _require(isinstance(table, dict), where, "needs a [guidance] table (planners.guidance.config format)")
    _known(table, GUIDANCE_KEYS, where)
    g = copy.deepcopy(table)
    entries = g.get("energy", [])
    entries = [entries] if isinstance(entries, dict) else entries
    _require(isinstance(entries, list) and all(isinstance(e, dict) for e in entries), where,
             "each [[guidance.energy]] must be a table")
    for entry in entries:
        kind = entry.get("type")
        keys = ENERGIES.get(kind, (None, {}))[1]
        if "agent" in keys:
            _adversary_row(entry, "agent", where)
        elif "rows" in keys:
            _adversary_row(entry, "rows", where)
        if kind in ("braking", "combined"):
            _plan_dt(entry, adv, where)
    if "energy" in g:
        g["energy"] = entries
    if "rows" in g:
        _adversary_row({"type": "(sampler)", "rows": g["rows"]}, "rows", where)
    parse_guidance({"guidance": g}, where)
    try:
        json.dumps(g)
    except TypeError:
        raise UserError(f"{where}: holds a value that is not a number, string, boolean, list or table") from None
    return g


# ---------------------------------------------------------------- files

def parse_scenario(doc: dict, source: Path) -> StressScenario:
    """A StressScenario from a parsed TOML document; `source` names it in errors and resolves relative paths."""
    where, base = str(source), source.parent
    _known(doc, TOP_LEVEL, where)
    name = _typed(doc.get("name", source.stem), "str", where, "name")
    _require(bool(name.strip()), where, "name must not be empty")
    description = _typed(doc.get("description", ""), "str", where, "description")
    background = _typed(doc.get("background", "reactive"), "str", where, "background")
    _require(background in BACKGROUNDS, where,
             f"unknown background {background!r}; choose one of {', '.join(BACKGROUNDS)}")
    scene = parse_scene(_table(doc, "scene", where), base, f"{where} [scene]")
    _require("adversary" in doc, where, "needs an [adversary] table")
    adv = parse_adversary(_table(doc, "adversary", where), base, f"{where} [adversary]")
    _require("guidance" in doc, where, "needs a [guidance] table")
    guidance = normalise_guidance(doc["guidance"], adv, f"{where} [guidance]")
    return StressScenario(name, adv.rule, description, scene, background, adv, guidance, where)


def library_dir() -> Path:
    return Path(str(resources.files(LIBRARY_PACKAGE)))


def library_names() -> list[str]:
    """Names of the shipped scenarios (file stems), sorted."""
    return sorted(p.stem for p in library_dir().glob("*.toml"))


def _is_path(text: str) -> bool:
    return text.endswith(".toml") or "/" in text or "\\" in text


def load_scenario(path_or_name: str | Path) -> StressScenario:
    """A scenario file, or a library name (`scenarios/stress/library/<name>.toml`)."""
    text = str(path_or_name)
    if isinstance(path_or_name, Path) or _is_path(text):
        path = Path(text).expanduser()
        _require(path.is_file(), text, "scenario file not found")
    else:
        path = library_dir() / f"{text}.toml"
        if not path.is_file():
            raise UserError(f"unknown stress scenario {text!r}; library: {', '.join(library_names())}")
    scn = parse_scenario(load_toml(path, "stress scenario file"), path)
    if path.resolve().parent != library_dir().resolve() and (scn.scene.network in PRESETS or scn.scene.route or
                                                             scn.scene.network.endswith(NET_SUFFIXES)):
        from scenarios.scene import check_fits  # noqa: PLC0415 - builds the network: only for user files

        check_fits(scn.scene, f"{path} [scene]")
    return scn


def _expand(token: str, names: list[str], base: Path) -> list[StressScenario]:
    kind = token.replace("-", "_")
    path = _local_path(token, base)
    if _is_path(token) and any(c in token for c in "*?["):
        matched = sorted(p for p in path.parent.glob(path.name) if p.is_file())
        _require(bool(matched), f"stress scenarios {token!r}", f"match no file in {path.parent}")
        return [load_scenario(p) for p in matched]
    if _is_path(token) or path.is_file():
        return [load_scenario(path)]
    if kind in RULES:
        return [s for s in (load_scenario(n) for n in names) if s.kind == kind]
    if any(c in token for c in "*?["):
        matched = fnmatch.filter(names, token)
        _require(bool(matched), f"stress scenarios {token!r}", f"match nothing; library: {', '.join(names)}")
        return [load_scenario(n) for n in matched]
    if token in names:
        return [load_scenario(token)]
    raise UserError(f"unknown stress scenario {token!r}; library: {', '.join(names)}; "
                    f"kinds: {', '.join(RULES)}; or a .toml path or a glob like cut-in-*")


def resolve_scenarios(spec: str | list[str] | None, base: Path | None = None) -> list[StressScenario]:
    """Names, .toml paths and file globs (relative to `base`, default the working directory), kinds (every
    library scenario of it) and name globs, comma-separated or listed; None -> one scenario of each kind
    (DEFAULT_SET). Duplicates are dropped, order kept."""
    base = Path.cwd() if base is None else Path(base)
    items = list(DEFAULT_SET) if spec is None else [spec] if isinstance(spec, str) else list(spec)
    tokens = [t.strip() for item in items for t in str(item).split(",") if t.strip()]
    _require(bool(tokens), "stress scenarios", "none given; name at least one (or leave the option out)")
    names = library_names()
    out: dict[str, StressScenario] = {}
    for token in tokens:
        for s in _expand(token, names, base):
            out.setdefault(s.source, s)
    return list(out.values())
