"""Setting a scene up in SUMO: network, route, demand, session, the ego's start."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from networks.errors import UserError
from networks.lanemap import LaneMap
from networks.presets import resolve_network
from networks.routes import choose_route, edge_lane_indices, edge_sizes, route_lanes, side_flows
from sumo_bridge.demand import EGO_TYPE, Demand, EgoStart, write_route_file
from sumo_bridge.external import ExternalVehicle
from sumo_bridge.session import SessionConfig, SumoSession
from sumo_bridge.traffic_models import check_lane_change_model, vtype_attributes
from sumo_bridge.vehicle import VehicleParams

from .nominal import NominalScenario

EGO_ID = "ego"


@dataclass
class Scene:
    scenario: NominalScenario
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


def prepare_scene(scn: NominalScenario, params: VehicleParams = VehicleParams()) -> Scene:
    """Resolve the network and place the ego; validates every name before anything runs."""
    vtype_attributes(scn.traffic_model)
    check_lane_change_model(scn.lane_change)
    net = resolve_network(scn.network)
    lm = LaneMap.from_net(net)
    choice = choose_route(lm)
    edges = choice.edges
    lanes = route_lanes(lm, edges)
    lengths, counts = edge_sizes(lm, edges)
    s, k = scn.ego_start, 0
    while k < len(edges) - 1 and s > lengths[k] - 20.0:
        s -= lengths[k]
        k += 1
    clamped = float(np.clip(s, 10.0, max(lengths[k] - 20.0, 10.0)))
    drivable = lm.lane_index[lm.lanes_of(edges[k])]  # SUMO indices of the lanes the ego may drive
    lane = int(drivable[np.argmin(np.abs(drivable - scn.ego_lane))])
    warnings = []
    if abs(clamped - s) > 1e-6:
        at = sum(lengths[:k]) + clamped
        warnings.append(f"ego_start {scn.ego_start:g} m is off the main route ({sum(lengths):.0f} m long, the ego "
                        f"needs 10 m behind and 20 m ahead on its edge): clamped to {at:.0f} m")
    if lane != scn.ego_lane:
        what = "does not exist" if scn.ego_lane > int(drivable.max()) else f"is not for {lm.vclass} vehicles"
        warnings.append(f"ego_lane {scn.ego_lane} {what} on edge {edges[k]} ({lm.vclass} lanes "
                        f"{', '.join(map(str, drivable))}): clamped to lane {lane}")
    lane_idx = lm.index[f"{edges[k]}_{lane}"]
    speed = scn.ego_speed if scn.ego_speed is not None else 0.8 * float(lm.speed_limit[lane_idx])
    return Scene(scn, net, lm, edges, lanes, edges[k], lane, clamped, speed, params, warnings, choice.reason)


def check_fits(scn: NominalScenario, where: str) -> None:
    """Refuse a scene whose own ego_start or ego_lane its own network cannot offer (a grid's `networks`
    factor may still move it to another network: there prepare_scene clamps with a warning)."""
    warnings = prepare_scene(scn).warnings
    if warnings:
        raise UserError(f"{where}: {warnings[0]}".replace(": clamped to", "; the nearest is"))


def _side_sources(scene: Scene, vph: float) -> list[tuple[list[str], float]]:
    """Crossing and merging flows from the other source edges (none from the ego's own: it would queue there)."""
    if vph <= 0:
        return []
    flows = side_flows(scene.lanemap, scene.route_edges, vph, np.random.default_rng(scene.scenario.seed))
    return [(edges, q) for edges, q in flows if edges[0] != scene.route_edges[0]]


def write_demand(scene: Scene, path: Path) -> Path:
    lm, scn = scene.lanemap, scene.scenario
    lengths, counts = edge_sizes(lm, scene.route_edges)
    start = sum(lengths[: scene.route_edges.index(scene.ego_edge)]) + scene.ego_pos
    first = int(lm.lanes_of(scene.route_edges[0])[0])
    speed = 0.8 * float(lm.speed_limit[first])
    density = scn.density if scn.flow is None else scn.flow / (3.6 * speed)
    if scn.routes is not None:  # the user's route file is the background: nothing generated beside the ego
        density = 0.0  # (side flows scale with it)
    demand = Demand(route_edges=scene.route_edges, edge_lengths=lengths, edge_lanes=counts,
                    edge_lane_index=edge_lane_indices(lm, scene.route_edges),
                    speed=speed, density=density,
                    keep_clear=(start - 30.0, start + 30.0), keep_clear_lane=scene.ego_lane,
                    extra_sources=_side_sources(scene, scn.side_traffic * density * speed * 3.6),
                    ego=EgoStart(EGO_ID, scene.route_edges.index(scene.ego_edge), scene.ego_lane, scene.ego_pos,
                                 scene.ego_speed, depart=scn.warmup))
    return write_route_file(path, demand, scn.traffic_model, scn.seed, scene.params, scn.model_overrides)


def start_session(scene: Scene, route_file: Path, fcd_path: Path | None = None, gui: bool = False,
                  traci: bool = False) -> SumoSession:
    scn = scene.scenario
    extra = [Path(scn.routes)] if scn.routes is not None else []
    session = SumoSession(SessionConfig(net_path=scene.net_path, route_files=[route_file, *extra], seed=scn.seed,
                                        lane_change=scn.lane_change, fcd_path=fcd_path, gui=gui, traci=traci))
    session.start()
    return session


def insert_ego(session: SumoSession, scene: Scene, external: bool) -> ExternalVehicle:
    """Step until the ego (first in the route file) is in; external=False leaves it to SUMO (the expert)."""
    route_id = f"r{scene.route_edges.index(scene.ego_edge)}"
    ego = ExternalVehicle(session.api, EGO_ID, route_id, EGO_TYPE, scene.params, scene.lanemap)
    v = session.api.vehicle
    steps = int(round(scene.scenario.warmup / session.config.step_length))
    for _ in range(steps):
        session.step()
    tries = 20 if steps == 0 else 200  # a warmed-up road may need a while to open a gap at the start
    for _ in range(tries):  # insertion can wait a step or two for a gap
        session.step()
        if EGO_ID in v.getIDList():
            if external:
                ego.detach(EGO_ID)
            return ego
    raise RuntimeError(f"SUMO could not insert the ego on {scene.ego_edge} lane {scene.ego_lane}")
