"""The grid file (TOML): factors whose cartesian product is the batch.

    name = "tm-sweep"                 # optional, default: the file's stem
    [batch]
    timeout_s = 120                   # per job; default 60 s + 10 x the simulated duration (stress: 120 + 20 x)
    plan_timeout_s = 5                # per planner call (reset, plan); default 30 s, capped by the job's timeout
    [grid]
    scenarios = ["nominal", "combined-*", "my_scenes/*.toml"]  # nominal, stress library names, globs, files
    guidance = ["none", "defend", "my.toml"]  # ego [guidance]: presets by name or files (other planners: none)
    planners = ["idm"]
    networks = ["highway-3lane", {family = "highway", lanes = [2, 3], curvature = ["straight", "s-curve"]}]
    traffic_models = ["idm", "krauss", {model = "idm", tau = {min = 1.0, max = 2.0, num = 3}}]
    lane_change = "lc2013"
    seeds = 4                          # the first 4 seeds, or a list, or a range table
    duration = 20.0
    routes = ["my.rou.xml", "run.sumocfg", "none"]  # your own background demand (route files or a .sumocfg's)
    begin = 25200                      # SUMO's clock at the start (your demand's time of day)
    ego = ["auto", "veh42"]            # the ego taken from your demand (auto: a long and busy route), by id
    ego_route = ["e1,e9"]              # or a new ego on the fastest path FROM,TO
    additional = "city.add.xml"        # SUMO additional files (signal programs, vTypes, ...; outputs dropped)

A stress scene takes the grid's factors as `nominal` does; a factor the grid leaves out (the network,
the traffic model and its overrides included) keeps the scene file's own value. A scene whose ego starts
shortly before an on-ramp merge, moved to another network, starts as far before that network's merge. Everything is checked
while the file is read (names, scene files, ranges, generator parameters, planner imports) so that a
bad grid fails with one line before any run starts.
"""
from __future__ import annotations

import dataclasses
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from networks.digests import file_sha256
from networks.errors import UserError
from networks.files import read_text, reading
from networks.bounds import TIMEOUT_S, Bound
from networks.presets import DEFAULT_NETWORK
from sumo_bridge.traffic_models import DEFAULT_TRAFFIC_MODEL

from scenarios.rollout import ROLLOUT_VERSION

from .netspec import NetworkSpec, PreparedNetwork, parse_networks
from .registry import NOMINAL_TIMEOUT, factor_names, normalise, scenario_kinds, scene_params
from .traffic import TrafficSpec, parse_traffic_models
from .values import expand, fail

NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,99}")  # a grid name is a directory name, never a path
HASH_VERSION = 1
MAX_RUNS = 100_000
TOP_LEVEL = ("name", "description", "batch", "grid", "ray")
STRUCTURAL = ("scenarios", "planners", "networks", "traffic_models", "seeds", "guidance", "routes")
CLOCK = ("begin", "ego", "ego_route", "additional")  # a SUMO scenario's clock and ego: in a job's params only where set
BATCH_KEYS = ("timeout_s", "plan_timeout_s", "max_jobs")
MAX_JOBS = Bound(1, 10_000_000, integer=True)  # what [batch] max_jobs may raise the MAX_RUNS limit to
STRESS_MODELS = 3  # guarded models in a stress job: the ego in its No-Adv and Adv runs, the adversary


@dataclass(frozen=True)
class RunSpec:
    """One cell of the grid, before its network is resolved: one job (a stress job is its No-Adv and Adv runs)."""

    scenario: str
    planner: str
    network: NetworkSpec
    traffic: TrafficSpec
    params: dict
    guidance: str | None = None  # [guidance] TOML steering a diffusion ego
    stress: Any = field(default=None, compare=False)  # the StressScenario of a stress kind
    timeout: tuple[float, float] = NOMINAL_TIMEOUT
    plan_timeout_s: float | None = None  # [batch] plan_timeout_s (None: the default, see plan_budget)

    def factors(self) -> dict[str, Any]:
        """Flat factor columns for the store and the reports."""
        out = {"scenario": self.scenario, "planner": self.planner, **self.network.factors(),
               **self.traffic.factors(), **self.params}
        if self.guidance:
            out["guidance"] = self.guidance
        if self.stress is not None:
            out["stress_kind"] = self.stress.kind
        return out

    def config(self, net: PreparedNetwork) -> dict:
        """The full configuration of the job: what its hash (identity) is computed over. Keys a nominal
        IDM run does not use are left out, so its hash is the one earlier versions gave it."""
        cfg = {"hash_version": HASH_VERSION, "scenario": self.scenario, "planner": self.planner,
               "network": net.identity(), "traffic": self.traffic_config(), "params": self.identity_params()}
        if self.stress is not None:
            cfg["stress"] = self.stress.identity()
        if self.guidance:
            cfg["ego_guidance"] = tomllib.loads(Path(self.guidance).read_text())
        weights = self.checkpoints()
        if weights:
            cfg["checkpoints"] = weights
        if self.plan_timeout_s is not None:  # it can change a result (a plan past it is the fallback)
            cfg["plan_timeout_s"] = self.plan_timeout_s
        return cfg

    def identity_params(self) -> dict:
        """The params as the hash sees them: route files by their content, not where they lie."""
        from networks.digests import routes_digest

        return {**self.params, **{k: f"sha256:{routes_digest(self.params[k])}" for k in ("routes", "additional")
                                  if self.params.get(k)}}

    def traffic_config(self) -> dict:
        return {"model": self.traffic.model, "overrides": self.traffic.vtype_overrides()}

    def weight_files(self) -> list[tuple[str, Path, str | None, str]]:
        """(role, file, decoder or None, who loads it) of every weight file the ego and the adversary load:
        what the job's identity hashes and what the batch checks before any worker."""
        from planners.registry import is_guidable, planner_checkpoints

        decoder = self.planner.partition("@")[0].removeprefix("diffusion-") if is_guidable(self.planner) else None
        out = [(f"ego:{p.name}", p, decoder, f"planner {self.planner}") for p in planner_checkpoints(self.planner)]
        if self.stress is not None:
            from planners.diffusion.planner import shipped_weights

            a = self.stress.adversary
            out.append(("adversary", Path(a.weights) if a.weights else shipped_weights(a.decoder), a.decoder,
                        f"stress scene {self.scenario} [adversary]" + (" weights" if a.weights else "")))
        return out

    def checkpoints(self) -> dict[str, str]:
        """sha256 of every weight file the ego and the adversary load, by role."""
        return {role: file_sha256(path) for role, path, _, _ in self.weight_files()}

    def scene_config(self, net: PreparedNetwork) -> dict:
        """What the scene's nominal rollout depends on (not the planner, not the adversary): its key."""
        return scene_config({"network": net.identity(), "traffic": self.traffic_config(), "params": self.params})

    def timeout_s(self) -> float:
        base, per_s = self.timeout
        return base + per_s * float(self.params.get("duration") or 20.0)

    def plan_budget(self, job_timeout: float, default: bool = False) -> float:
        """Seconds per call into the ego planner (sumo_bridge.guard.plan_budget, the rule `run` follows too):
        the grid's plan_timeout_s, at most job_timeout / (models + 1) (a UserError above it), else (and with
        default=True: the adversary's budget, never the grid's) DEFAULT_PLAN_TIMEOUT_S within that bound, so
        that each guarded model of the job (1; a stress job 3) can time out once and the job still finish as
        a job, not as a timeout. The default job timeouts never cap the default budget."""
        from sumo_bridge.guard import plan_budget

        models = STRESS_MODELS if self.stress is not None else 1
        return plan_budget(job_timeout, None if default else self.plan_timeout_s, models,
                           "[batch] plan_timeout_s (stress: --plan-timeout)", f"the job timeout of {self.scenario}")


def scene_config(job_config: dict) -> dict:
    """The scene part of a job's configuration (RunSpec.config, as the store keeps it): its rollout's key."""
    return {"rollout_version": ROLLOUT_VERSION, "network": job_config["network"], "traffic": job_config["traffic"],
            "scene": scene_params(job_config["params"])}


@dataclass
class RayOptions:
    """How a Ray cluster gets code that is not installed on its nodes."""

    py_modules: list[str] = field(default_factory=list)


@dataclass
class Grid:
    name: str
    path: Path
    text: str
    runs: list[RunSpec]
    timeout_s: float | None = None
    ray: RayOptions = field(default_factory=RayOptions)
    plan_timeout_s: float | None = None

    def run_timeout(self, spec: RunSpec) -> float:
        return self.timeout_s if self.timeout_s is not None else spec.timeout_s()


def load_grid(path: str | Path) -> Grid:
    path = Path(path)
    text = read_text(path, "grid file")
    with reading(path, "grid file"):
        data = tomllib.loads(text)
    return parse_grid(data, path, text)


def parse_grid(data: dict, path: Path, text: str = "") -> Grid:
    unknown = sorted(set(data) - set(TOP_LEVEL))
    if unknown:
        raise UserError(f"grid {path.name}: unknown key {unknown[0]!r} at the top level; "
                        f"expected {', '.join(TOP_LEVEL)} (factors go under [grid])")
    if "name" in data:
        name = str(data["name"])
        if not NAME.fullmatch(name):
            raise fail("name", f"{name!r} must be letters, digits, '.', '_' or '-' (it names the default batch "
                               "directory runs/<name>)")
    else:  # the file's stem, made a directory name
        name = re.sub(r"[^A-Za-z0-9_.-]+", "-", path.stem.removesuffix(".grid")).strip(".-")[:100] or "grid"
    timeout, plan_timeout, max_runs = _batch_options(data.get("batch", {}))
    ray = _ray_options(data.get("ray", {}))
    if not data.get("grid"):
        raise UserError(f"grid {path.name}: no [grid] table, or an empty one: nothing to run; set at least one "
                        "factor, e.g. [grid] seeds = 3 (see scenarios/grids/example.toml)")
    runs = expand_grid(_table(data["grid"], "[grid]"), path.parent, max_runs)
    if plan_timeout is not None:
        runs = [dataclasses.replace(r, plan_timeout_s=plan_timeout) for r in runs]
    return Grid(name, path, text, runs, timeout, ray, plan_timeout)


def _table(value: Any, where: str) -> dict:
    if not isinstance(value, dict):
        raise fail(where, "must be a table")
    return value


def _batch_options(raw: Any) -> tuple[float | None, float | None, int]:
    """[batch] timeout_s and plan_timeout_s (None: not set), and max_jobs (default MAX_RUNS)."""
    raw = _table(raw, "[batch]")
    for key in raw:
        if key not in BATCH_KEYS:
            raise fail("[batch]", f"unknown key {key!r}; expected {', '.join(BATCH_KEYS)}")
    out = []
    for key in ("timeout_s", "plan_timeout_s"):
        t = raw.get(key)
        why = None if t is None else TIMEOUT_S.problem(t)
        if why is not None:
            raise fail(f"[batch] {key}", f"{t!r} {why} (seconds)")
        out.append(None if t is None else float(t))
    limit = raw.get("max_jobs", MAX_RUNS)
    why = MAX_JOBS.problem(limit)
    if why is not None:
        raise fail("[batch] max_jobs", f"{limit!r} {why}")
    return out[0], out[1], int(limit)


def _ray_options(raw: Any) -> RayOptions:
    raw = _table(raw, "[ray]")
    for key in raw:
        if key != "py_modules":
            raise fail("[ray]", f"unknown key {key!r}; expected py_modules")
    mods = raw.get("py_modules", [])
    if not isinstance(mods, list) or not all(isinstance(m, str) for m in mods):
        raise fail("[ray] py_modules", "must be a list of module names")
    return RayOptions(list(mods))


def _names(grid: dict, key: str, default: str) -> list[str]:
    levels = expand(key, grid.get(key, default))
    for i, v in enumerate(levels):
        if not isinstance(v, str):
            raise fail(f"{key}[{i}]", f"{v!r} must be a name")
    return levels


def check_planner(where: str, spec: str) -> None:
    """The registry's one parse of a planner spec (constructed only in the workers), errors named by `where`."""
    from planners.registry import PlannerSpecError, parse_planner

    try:
        parse_planner(spec)
    except PlannerSpecError as err:
        message = str(err)
        raise fail(where, message.partition(": ")[2] if message.startswith("planner ") else message) from None


def _seeds(raw: Any, max_runs: int = MAX_RUNS) -> list[int]:
    if isinstance(raw, int) and not isinstance(raw, bool):
        if raw < 1:
            raise fail("seeds", f"{raw} must be >= 1 (the first N seeds), a list or a range table")
        if raw > max_runs:
            raise fail("seeds", f"{raw} seeds make more than {max_runs} jobs; split the grid or raise "
                                "[batch] max_jobs")
        return list(range(raw))
    levels = expand("seeds", raw, integer=True)
    for v in levels:
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise fail("seeds", f"{v!r} must be an integer >= 0")
    return levels


def _guidance(grid: dict, base_dir: Path) -> list[str | None]:
    """The ego-guidance levels: [guidance] TOML files (relative to the grid), preset names or "none", each checked."""
    from planners.guidance.named import guidance_path

    out: list[str | None] = []
    for i, v in enumerate(_names(grid, "guidance", "none")):
        if v == "none":
            out.append(None)
            continue
        try:
            path = guidance_path(v, base_dir)
            from planners.guidance.config import load_guidance  # torch: only when a guidance file is named

            load_guidance(path)
        except UserError as err:
            raise fail(f"guidance[{i}]", str(err)) from None
        out.append(str(path))
    return list(dict.fromkeys(out))


def expand_grid(grid: dict, base_dir: Path, max_runs: int = MAX_RUNS) -> list[RunSpec]:
    """All cells of the grid, in a fixed order (seeds innermost), duplicates removed."""
    from planners.registry import GUIDABLE, is_guidable

    scenarios = _names(grid, "scenarios", "nominal")
    kinds = scenario_kinds(scenarios, base_dir)
    param_names = {p for kind in kinds for p in kind.params}
    known = set(STRUCTURAL) | set(CLOCK) | factor_names()
    for key in grid:
        if key not in known or key == "seed":
            raise fail(key, f"unknown factor {key!r}; known factors: {', '.join(sorted(known - {'seed'}))}")
        if key not in STRUCTURAL and key not in CLOCK and key not in param_names:
            raise fail(key, f"factor {key!r} does not apply to scenarios {', '.join(scenarios)}")
    planners = _names(grid, "planners", "idm")
    for i, p in enumerate(planners):
        check_planner(f"planners[{i}]", p)
    guidance = _guidance(grid, base_dir)
    if any(guidance) and not any(is_guidable(p) for p in planners):
        raise fail("guidance", f"steers the diffusion planners only ({', '.join(GUIDABLE)}); none is in planners")
    networks = parse_networks(grid["networks"], base_dir) if "networks" in grid else None
    traffic = parse_traffic_models(grid["traffic_models"]) if "traffic_models" in grid else None
    seeds = _seeds(grid["seeds"], max_runs) if "seeds" in grid else None  # None: each scene's own seed
    routes = _routes(grid, base_dir) if "routes" in grid else [None]  # None: each scene's own demand
    clocks = _clocks(grid, base_dir)

    runs: list[RunSpec] = []
    for kind in kinds:
        nets = networks or parse_networks(kind.default_network() or DEFAULT_NETWORK, base_dir)
        own = kind.default_traffic()
        models = traffic or ([TrafficSpec(own[0], tuple(sorted(own[1].items())))] if own
                             else parse_traffic_models(DEFAULT_TRAFFIC_MODEL))
        levels: list[tuple[str, list]] = []
        for name, param in kind.params.items():
            if name == "seed":
                continue
            values = expand(name, grid[name], integer=param.integer) if name in grid else [param.default]
            for i, v in enumerate(values):
                if name in grid:
                    param.check(f"{name}[{i}]" if len(values) > 1 else name, v)
            levels.append((name, values))
        levels.append(("seed", seeds or [kind.params["seed"].default]))
        combos: list[dict] = [{}]
        for name, values in levels:
            combos = [{**c, name: v} for c in combos for v in values]
            if len(combos) * len(planners) * len(nets) * len(models) * len(guidance) > max_runs:
                raise UserError(f"grid expands to more than {max_runs} jobs; split it or raise [batch] max_jobs")
        for planner in planners:
            for g in (guidance if is_guidable(planner) else [None]):
                for net in nets:
                    placed = _placement(kind, net, networks is not None and "ego_start" not in grid, base_dir)
                    for tm in models:
                        for rf in routes:
                            for clock in clocks:
                                for combo in combos:
                                    params = {**normalise(kind, combo), **placed, **_demand(rf), **clock}
                                    runs.append(RunSpec(kind.name, planner, net, tm, params, g, kind.stress,
                                                        kind.timeout))
    unique = {_key(r): r for r in runs}
    return list(unique.values())


def _routes(grid: dict, base_dir: Path) -> list[str | None]:
    """The `routes` levels: route files or .sumocfg files (relative to the grid), "none" for the generated demand."""
    from networks.sumocfg import check_routes

    out: list[str | None] = []
    for i, v in enumerate(_names(grid, "routes", "none")):
        try:
            out.append(None if v == "none" else check_routes(v, f"routes[{i}]", base_dir))
        except UserError as err:
            raise fail(f"routes[{i}]", str(err)) from None
    return list(dict.fromkeys(out))


def _clocks(grid: dict, base_dir: Path) -> list[dict]:
    """The levels of the clock factors (begin, ego, ego_route "FROM,TO", additional files relative to the grid),
    one dict per combination, holding only the factors the grid sets."""
    from scenarios.scene_config import SCENE_BOUNDS

    combos: list[dict] = [{}]
    for key in CLOCK:
        if key not in grid:
            continue
        raw = grid[key]
        levels = raw if isinstance(raw, list) else [raw]
        values = []
        for i, v in enumerate(levels):
            where = f"{key}[{i}]" if isinstance(raw, list) else key
            if key == "begin":
                why = SCENE_BOUNDS["begin"].problem(v)
                if why is not None:
                    raise fail(where, f"{v!r} {why}")
                values.append(float(v))
                continue
            if not isinstance(v, str) or not v.strip():
                raise fail(where, f"{v!r} must be a string")
            if key == "ego_route":
                ends = [e.strip() for e in v.split(",")]
                if len(ends) != 2 or not all(ends):
                    raise fail(where, f"{v!r}: expected \"FROM,TO\" (two edge ids)")
                values.append(ends)
            elif key == "additional":
                files = [(base_dir / Path(f.strip()).expanduser()).resolve() for f in v.split(",") if f.strip()]
                for f in files:
                    if not f.is_file():
                        raise fail(where, f"additional file {f} does not exist")
                values.append(",".join(str(f) for f in files))
            else:
                values.append(v.strip())
        combos = [{**c, key: v} for c in combos for v in values]
    return combos


def _demand(routes: str | None) -> dict:
    return {} if routes is None else {"routes": routes}


def _placement(kind, net: NetworkSpec, replaced: bool, base_dir: Path) -> dict:
    """A merge scene (its ego starts shortly before an on-ramp merge) moved to another network starts its ego as
    far before that network's first merge (scenarios.scene.merge_anchor; none there: the job is skipped, why
    said); on its own network, or where the grid sets ego_start, the scene's own ego_start stands."""
    if kind.stress is None or not replaced or kind.stress.scene.ego_before_merge is not None:
        return {}
    if net in parse_networks(kind.default_network(), base_dir):
        return {}
    from scenarios.scene import merge_anchor

    anchor = merge_anchor(kind.stress.scene)
    return {} if anchor is None else {"ego_before_merge": anchor}


def _key(r: RunSpec) -> tuple:
    return (r.scenario, r.planner, r.guidance, r.network, r.traffic,
            tuple(sorted((k, repr(v)) for k, v in r.params.items())))
