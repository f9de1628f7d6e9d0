"""Setting a scene up in SUMO: network, route, demand, session, the ego's start."""
from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from networks.errors import UserError
from networks.lanemap import LaneMap
from networks.presets import resolve_network
from networks.routes import (RouteChoice, check_route, choose_route, edge_sizes,
                             first_route_signal, merges, route_lanes, side_flows)
from sumo_bridge.demand import EGO_TYPE, EgoStart, free_speed, route_demand, write_route_file
from sumo_bridge.external import ExternalVehicle
from sumo_bridge.session import SessionConfig, SumoError, SumoSession
from sumo_bridge.signal_timing import green_in
from sumo_bridge.traffic_models import check_lane_change_model, vtype_attributes
from sumo_bridge.vehicle import VehicleParams

from .scene_config import AUTO_EGO, SceneConfig

EGO_ID = "ego"


class EgoNotInserted(SumoError, RuntimeError):
    """SUMO found no gap to insert the ego in this seed's traffic (a scene without a run, not a failure)."""


@dataclass
class Scene:
    scenario: SceneConfig
    net_path: Path
    lanemap: LaneMap
    route_edges: list[str]
    route_lanes: np.ndarray
    ego_edge: str
    ego_lane: int
    ego_pos: float
    ego_speed: float
    params: VehicleParams
    warnings: list[str] = field(default_factory=list)  # the ego's start, clamped to what the network offers
    route_reason: str = ""  # why this main route (result.json records it)
    unfit: str | None = None  # why the network cannot host the scene (no on-ramp for ego_before_merge), or None
    ego_light: tuple[str, int] | None = None  # (light, link) that ego_green_after times, or None
    begin: float = 0.0  # s: SUMO's clock at the start
    ego_id: str = EGO_ID  # the ego's SUMO id: a demand vehicle's where the ego is taken from the demand
    ego_depart: float = 0.0  # s of SUMO's clock when the ego departs (after the warm-up)
    from_demand: bool = False  # the ego is a vehicle of the demand (its route, its type's size), taken over

    @property
    def warmup_s(self) -> float:
        return self.ego_depart - self.begin

    def key(self) -> str:
        """The scene's identity by content: its configuration with the network, route and additional files as
        their sha256 (an edited .net.xml or a regenerated preset is another scene), for every cache of its runs."""
        from networks.digests import file_sha256, net_digest

        doc = {**self.scenario.to_dict(), "network": net_digest(self.net_path)}
        for files in ("routes", "additional"):
            if getattr(self.scenario, files) is not None:
                doc[files] = [file_sha256(f) for f in getattr(self.scenario, files).split(",")]
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]


def prepare_scene(scn: SceneConfig, params: VehicleParams = VehicleParams()) -> Scene:
    """Resolve the network and place the ego; validates every name before anything runs.

    The ego drives the scene's `route` where the network has it for the ego's class, else the route
    `choose_route` picks (with a warning when a named one did not fit); it starts at `ego_start`, or
    `ego_before_merge` m before the route's first on-ramp merge (none: the scene is `unfit`, with why);
    a start or lane the route cannot offer is clamped with a warning.
    """
    vtype_attributes(scn.traffic_model)
    check_lane_change_model(scn.lane_change)
    net = resolve_network(scn.network)
    lm = LaneMap.from_net(net)
    timing = _timing(scn, lm)
    if scn.ego is not None:
        return _demand_ego(scn, params, net, lm, timing)
    choice, warnings = _ego_route(lm, scn, timing)
    edges, reason = choice.edges, choice.reason
    lanes = route_lanes(lm, edges)
    lengths, counts = edge_sizes(lm, edges)
    start, what, unfit = scn.ego_start, f"ego_start {scn.ego_start:g} m", None
    if scn.ego_route:  # a new ego from the start of its first edge
        start = 10.0
    if scn.ego_before_merge is not None:
        start, where, unfit = _before_merge(lm, edges, scn.ego_before_merge, Path(scn.network).name)
        what = f"the start {where}"
        if unfit is None:
            reason += f"; the ego starts {where}"
    s, k = start, 0
    while k < len(edges) - 1 and s > lengths[k] - 20.0:
        s -= lengths[k]
        k += 1
    clamped = float(np.clip(s, 10.0, max(lengths[k] - 20.0, 10.0)))
    drivable = lm.lane_index[lm.lanes_of(edges[k])]  # SUMO indices of the lanes the ego may drive
    lane = int(drivable[np.argmin(np.abs(drivable - scn.ego_lane))])
    if abs(clamped - s) > 1e-6 and unfit is None:
        at = sum(lengths[:k]) + clamped
        warnings.append(f"{what} is off the main route ({sum(lengths):.0f} m long, the ego "
                        f"needs 10 m behind and 20 m ahead on its edge): clamped to {at:.0f} m")
    if lane != scn.ego_lane:
        kind = "does not exist" if scn.ego_lane > int(drivable.max()) else f"is not for {lm.vclass} vehicles"
        warnings.append(f"ego_lane {scn.ego_lane} {kind} on edge {edges[k]} ({lm.vclass} lanes "
                        f"{', '.join(map(str, drivable))}): clamped to lane {lane}")
    lane_idx = lm.index[f"{edges[k]}_{lane}"]
    speed = scn.ego_speed if scn.ego_speed is not None else 0.8 * float(lm.speed_limit[lane_idx])
    light = None
    if scn.ego_green_after is not None:
        light = first_route_signal(lm, edges, edges[k], lane)
        if light is None:
            warnings.append(f"ego_green_after {scn.ego_green_after:g} s: no traffic light on the ego's route "
                            f"ahead of it on {Path(scn.network).name}; the lights run as programmed")
    begin, warmup = timing.begin, timing.warmup()
    return Scene(scn, net, lm, edges, lanes, edges[k], lane, clamped, speed, params, warnings, reason, unfit, light,
                 begin=begin, ego_depart=begin + warmup)


@dataclass
class _Timing:
    """The scene's clock: SUMO's begin, the warm-up (None: until the demand's vehicle count settles) and the
    demand as read before the run (None: generated demand)."""

    scn: SceneConfig
    begin: float
    router: object | None = None  # networks.user_demand.Router
    departures: list | None = None  # [networks.user_demand.Departure] SUMO will insert
    skipped: dict | None = None  # vehicle id -> why SUMO will not insert it

    def warmup(self) -> float:
        if self.scn.warmup is not None:
            return float(self.scn.warmup)
        if not self.departures:
            return 0.0
        from networks.user_demand import settle_time

        return settle_time(self.departures, self.router, self.begin)


def _timing(scn: SceneConfig, lm: LaneMap) -> _Timing:
    """Read the user's demand where the scene needs it (its own clock, an ego from it, an automatic warm-up or
    a route FROM,TO): a run that would start on an empty network is one line saying why."""
    timing = _Timing(scn, float(scn.begin or 0.0), skipped={})
    if scn.ego is None and scn.begin is None and scn.warmup is not None and not scn.ego_route:
        return timing  # as before: nothing read
    from networks.user_demand import Router, read_departures

    timing.router = Router(lm)
    if scn.routes is None:
        if scn.ego is not None:
            raise UserError(f"ego {scn.ego}: an ego taken from the demand needs your own demand (route files or a "
                            ".sumocfg with route-files)")
        return timing
    every = read_departures(scn.routes, timing.router, "route")
    deps = timing.departures = [d for d in every if not d.ignored]
    timing.skipped = {d.vid: d.ignored for d in every if d.ignored}
    begin = timing.begin
    end = begin + (timing.warmup() if scn.ego is None or scn.ego == AUTO_EGO else 0.0) + scn.duration
    if scn.ego is None or scn.ego == AUTO_EGO:
        if not any(begin <= d.depart < end for d in deps):  # SUMO drops what departs before its begin
            span = (f"the demand departs between {deps[0].depart:g} s and {deps[-1].depart:g} s" if deps
                    else "the demand has no vehicle with a departure time")
            raise UserError(f"no vehicle departs between {begin:g} s and {end:g} s: {span}"
                            + (f" (SUMO's clock begins at {begin:g} s; --begin moves it)" if deps else ""))
    return timing


def _demand_ego(scn: SceneConfig, params: VehicleParams, net: Path, lm: LaneMap, timing: _Timing) -> Scene:
    """The ego as a vehicle of the demand: `scn.ego` by id, or AUTO_EGO the one with a long and busy route that
    departs after the warm-up; SUMO inserts it at its departure, the run takes it over there."""
    from networks.user_demand import choose_ego

    deps, begin = timing.departures, timing.begin
    if scn.ego == AUTO_EGO:
        after = begin + timing.warmup()
        choice = choose_ego(deps, timing.router, after, fits=lambda d: _fits(lm, d.edges))
        if choice is None:
            raise UserError(f"no vehicle of the demand departs after the warm-up, at {after:g} s, on a route over "
                            f"{lm.vclass} lanes: give --warmup, --begin or --ego VEH_ID")
        dep, reason = choice.departure, choice.reason
    else:
        found = [d for d in deps if d.vid == scn.ego]
        if not found and scn.ego in timing.skipped:
            raise UserError(f"ego {scn.ego}: {timing.skipped[scn.ego]}")
        if not found:
            some = ", ".join(d.vid for d in deps[:3])
            raise UserError(f"ego {scn.ego}: the demand has no vehicle {scn.ego!r} ({len(deps)} vehicles"
                            + (f", e.g. {some}" if some else "") + "; a flow's k-th vehicle is FLOW.k)")
        dep = found[0]
        if dep.depart < begin:
            raise UserError(f"ego {scn.ego}: it departs at {dep.depart:g} s, before the run begins at {begin:g} s")
        if not dep.edges:
            raise UserError(f"ego {scn.ego}: its route is not over {lm.vclass} lanes of the network, or not known "
                            "before the run (a route distribution)")
        reason = f"vehicle {dep.vid} of the demand, as named"
    try:
        edges = check_route(lm, list(dep.edges))
    except UserError as err:
        raise UserError(f"ego {dep.vid}: its route does not fit the network: {err}") from None
    lanes = route_lanes(lm, edges)
    lane = int(lm.lane_index[lm.lanes_of(edges[0])][0])
    return Scene(scn, net, lm, edges, lanes, edges[0], lane, 0.0, 0.0, params, [], reason, None, None,
                 begin=begin, ego_id=dep.vid, ego_depart=dep.depart, from_demand=True)


def _fits(lm: LaneMap, edges) -> bool:
    try:
        check_route(lm, list(edges))
        return True
    except UserError:
        return False


def _ego_route(lm: LaneMap, scn: SceneConfig, timing: _Timing | None = None) -> tuple[RouteChoice, list[str]]:
    """The scene's named route where the network has it, else choose_route's (with a warning for a named one);
    `ego_route` FROM, TO: the fastest path between them, as SUMO routes a trip."""
    if scn.ego_route:
        a, b = scn.ego_route
        for e in (a, b):
            if e not in lm.edge_index:
                raise UserError(f"ego route {a},{b}: the network has no edge {e!r} for {lm.vclass} vehicles")
        from networks.user_demand import Router

        router = timing.router if timing is not None and timing.router is not None else Router(lm)
        edges = router.path(a, b)
        if edges is None:
            raise UserError(f"ego route {a},{b}: no road of the network leads from edge {a!r} to edge {b!r}")
        return RouteChoice(edges, sum(edge_sizes(lm, edges)[0]),
                           f"a new ego on the fastest path from {a} to {b}: {len(edges)} edges"), []
    if not scn.route:
        return choose_route(lm), []
    try:
        edges = check_route(lm, scn.route)
    except UserError as err:
        choice = choose_route(lm)
        return choice, [f"the scene's route does not fit this network ({err}): the ego drives {choice.reason}"]
    return RouteChoice(edges, sum(edge_sizes(lm, edges)[0]), f"the scene's route: {len(edges)} edges"), []


def _before_merge(lm: LaneMap, edges: list[str], before: float, net: str) -> tuple[float, str, str | None]:
    """The start `before` m ahead of the route's first on-ramp merge that leaves the ego 10 m behind it (else the
    first merge's), where that is in words, and why the scene does not fit (no merge at all) or None."""
    at = merges(lm, edges)
    if not at:
        return 0.0, "", (f"network {net} has no on-ramp merging into the ego's route, and the scene starts "
                         f"the ego {before:g} m before one")
    m = next((m for m in at if m - before >= 10.0), at[0])
    return m - before, f"{before:g} m before the on-ramp merge at {m:.0f} m", None


MERGE_WINDOW = 300.0  # m: a scene whose ego starts at most this far before an on-ramp merge is a merge scene


def merge_anchor(scn: SceneConfig) -> float | None:
    """How far before the first on-ramp merge of its own route the scene starts the ego (within MERGE_WINDOW;
    None: not a merge scene). On another network the ego then starts as far before that network's merge."""
    key = (scn.network, scn.ego_start, scn.ego_lane, tuple(scn.route or ()), scn.ego_before_merge)
    if key not in _ANCHORS:
        scene = prepare_scene(scn)
        lengths, _ = edge_sizes(scene.lanemap, scene.route_edges)
        start = sum(lengths[: scene.route_edges.index(scene.ego_edge)]) + scene.ego_pos
        ahead = [m - start for m in merges(scene.lanemap, scene.route_edges) if 0.0 < m - start <= MERGE_WINDOW]
        _ANCHORS[key] = round(ahead[0], 1) if ahead else None
    return _ANCHORS[key]


_ANCHORS: dict[tuple, float | None] = {}


def check_fits(scn: SceneConfig, where: str) -> None:
    """Refuse a scene whose own route, ego_start or ego_lane its own network cannot offer (a grid's `networks`
    factor may still move it to another network: there prepare_scene falls back and clamps with a warning)."""
    scene = prepare_scene(scn)
    if scn.route:
        try:
            check_route(scene.lanemap, scn.route)
        except UserError as err:
            raise UserError(f"{where}: route: {err}") from None
    if scene.unfit:
        raise UserError(f"{where}: {scene.unfit}")
    if scene.warnings:
        raise UserError(f"{where}: {scene.warnings[0]}".replace(": clamped to", "; the nearest is"))


def _side_sources(scene: Scene, vph: float) -> list[tuple[list[str], float]]:
    """Crossing and merging flows from the other source edges (none from the ego's own: it would queue there)."""
    if vph <= 0:
        return []
    flows = side_flows(scene.lanemap, scene.route_edges, vph, np.random.default_rng(scene.scenario.seed))
    return [(edges, q) for edges, q in flows if edges[0] != scene.route_edges[0]]


def write_demand(scene: Scene, path: Path) -> Path:
    lm, scn = scene.lanemap, scene.scenario
    lengths, _ = edge_sizes(lm, scene.route_edges)
    start = sum(lengths[: scene.route_edges.index(scene.ego_edge)]) + scene.ego_pos
    speed = free_speed(lm, scene.route_edges)
    density = scn.density if scn.flow is None else scn.flow / (3.6 * speed)
    if scn.routes is not None:  # the user's route file is the background: nothing generated beside the ego
        density = 0.0  # (side flows scale with it)
    ego = None if scene.from_demand else EgoStart(EGO_ID, scene.route_edges.index(scene.ego_edge), scene.ego_lane,
                                                  scene.ego_pos, scene.ego_speed, depart=scene.ego_depart)
    demand = dataclasses.replace(
        route_demand(lm, scene.route_edges, density, _side_sources(scene, scn.side_traffic * density * speed * 3.6)),
        keep_clear=(start - 30.0, start + 30.0), keep_clear_lane=scene.ego_lane, ego=ego)
    return write_route_file(path, demand, scn.traffic_model, scn.seed, scene.params, scn.model_overrides)


def start_session(scene: Scene, route_file: Path, fcd_path: Path | None = None, gui: bool = False,
                  traci: bool = False) -> SumoSession:
    from networks.sumocfg import kept_additional

    scn = scene.scenario
    extra = [Path(f) for f in scn.routes.split(",")] if scn.routes is not None else []
    additional = kept_additional(scn.additional, route_file.parent) if scn.additional else []
    session = SumoSession(SessionConfig(net_path=scene.net_path, route_files=[route_file, *extra],
                                        additional_files=additional, begin=scene.begin, seed=scn.seed,
                                        lane_change=scn.lane_change, fcd_path=fcd_path, gui=gui, traci=traci))
    session.start()
    return session


DEMAND_EGO_TRIES = 600  # steps (60 s) SUMO may hold back a demand vehicle for want of room where it departs


def insert_ego(session: SumoSession, scene: Scene, external: bool) -> ExternalVehicle:
    """Step until the ego (first in the route file, or the demand's vehicle) is in; external=False leaves it to
    SUMO (the expert). A demand ego is taken over with the route SUMO gave it and its vType's size."""
    vid = scene.ego_id
    v = session.api.vehicle
    steps = int(round(scene.warmup_s / session.config.step_length))
    for _ in range(steps):
        session.step()
    # a warmed-up road may need a while to open a gap at the start; a demand vehicle waits as SUMO makes it
    tries = DEMAND_EGO_TRIES if scene.from_demand else 20 if steps == 0 else 200
    for _ in range(tries):  # insertion can wait a step or two for a gap
        session.step()
        if vid in v.getIDList():
            if scene.ego_light is not None:  # timed from the ego's departure, whenever a gap let it in
                green_in(session.api, *scene.ego_light, scene.scenario.ego_green_after)
            ego = _demand_ego_vehicle(session, scene) if scene.from_demand else ExternalVehicle(
                session.api, vid, f"r{scene.route_edges.index(scene.ego_edge)}", EGO_TYPE, scene.params, scene.lanemap)
            if external:
                ego.detach(vid)
            return ego
    if scene.from_demand:
        raise EgoNotInserted(f"SUMO did not insert vehicle {vid} of the demand within {tries * 0.1:g} s of its "
                             f"departure at {scene.ego_depart:g} s")
    raise EgoNotInserted(f"SUMO could not insert the ego on {scene.ego_edge} lane {scene.ego_lane}")


def _demand_ego_vehicle(session: SumoSession, scene: Scene) -> ExternalVehicle:
    """The demand's vehicle as the ego: the route SUMO gave it (a trip is routed at insertion) becomes the
    scene's route, its vType's length and width the ego's size (the axle positions scaled with the length)."""
    api, vid = session.api, scene.ego_id
    route = [e for e in api.vehicle.getRoute(vid)]
    if route != scene.route_edges and all(e in scene.lanemap.edge_index for e in route):
        scene.route_edges, scene.route_lanes = route, route_lanes(scene.lanemap, route)
        scene.ego_edge = route[0]
    f = api.vehicle.getLength(vid) / scene.params.length
    scene.params = dataclasses.replace(scene.params, width=api.vehicle.getWidth(vid),
                                       front_length=scene.params.front_length * f,
                                       rear_length=scene.params.rear_length * f,
                                       wheelbase=scene.params.wheelbase * f)
    route_id = f"ego.route.{vid}"  # its own may be a flow's internal one that vehicle.add refuses (its ghost)
    api.route.add(route_id, route)
    return ExternalVehicle(api, vid, route_id, api.vehicle.getTypeID(vid), scene.params, scene.lanemap)


@dataclass
class SceneWorld:
    """A scene of traffic as the closed loop's world (scenarios.closed_loop.World), prepared once.

    `rollout`: the scene's SUMO-driven rollout where the caller has it (the batch engine, a stress job):
    the expert comes from it; else from the single-run cache, keyed by the scene's content.
    """

    scene: Scene
    rollout: object | None = None  # scenarios.rollout.Rollout
    stop_on_collision: bool = False
    traci: bool = False  # SUMO through TraCI instead of libsumo (the loop's cost over a socket)

    @classmethod
    def of(cls, scn: "SceneConfig | Scene", rollout: object | None = None) -> "SceneWorld":
        return cls(scn if isinstance(scn, Scene) else prepare_scene(scn), rollout)

    @property
    def seed(self) -> int:
        return self.scene.scenario.seed

    @property
    def duration(self) -> float:
        return self.scene.scenario.duration

    @property
    def warnings(self) -> list[str]:
        return self.scene.warnings

    @property
    def lanemap(self) -> LaneMap:
        return self.scene.lanemap

    def start(self, external: bool, fcd_path: Path | None = None, gui: bool = False,
              work_dir: Path | None = None):
        from .closed_loop import Stage

        scene = self.scene
        if work_dir is None:
            raise ValueError("a scene's run writes its demand: give the run a work directory")
        session = start_session(scene, write_demand(scene, Path(work_dir) / "routes.rou.xml"), fcd_path=fcd_path,
                                gui=gui, traci=self.traci)
        try:
            ego = insert_ego(session, scene, external=external)
        except BaseException:
            session.close()
            raise
        return Stage(session, ego, scene.lanemap, scene.net_path, scene.route_edges, scene.route_lanes, ego.params)

    def expert(self, progress: bool) -> np.ndarray:
        from .rollout import cached_expert_path

        if self.rollout is not None:
            return self.rollout.expert_path()
        return cached_expert_path(self.scene, progress=progress)

    def describe(self) -> dict:
        scene = self.scene
        ego = {"edge": scene.ego_edge, "lane": scene.ego_lane, "pos": scene.ego_pos, "speed": scene.ego_speed}
        out = {"scenario": scene.scenario.to_dict(), "net_path": str(scene.net_path),
               "route_edges": scene.route_edges, "route_reason": scene.route_reason, "ego": ego}
        if scene.from_demand or scene.begin or scene.scenario.warmup is None:
            ego.update({"vehicle": scene.ego_id, "from_demand": scene.from_demand, "depart_s": scene.ego_depart,
                        "length": round(scene.params.length, 3), "width": round(scene.params.width, 3)})
            out.update({"begin_s": scene.begin, "warmup_s": round(scene.warmup_s, 3)})
        return out

    def label(self) -> str:
        return self.scene.scenario.network
