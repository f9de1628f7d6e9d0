"""`sumo-bridge run --scenario FILE.xosc`: any planner drives the ego against an OpenSCENARIO file's script.

The road is the file's .xodr, imported once and cached (networks.imports); its net's netOffset maps xosc
positions into the net frame. The scripted vehicles are non-reactive: each step their next pose comes from
their actions (scenarios.openscenario.motion) and is placed into SUMO with sumo_bridge.external.place, the
way scenarios.stress.background places a recorded background; the ego is the one vehicle driven from
Python (a ControlledVehicle under the planner, as in every run), from the file's initial pose and speed,
along the route its waypoints give. The run directory is the usual one (result.json, runlog.npz,
fcd.xml, the sumo-gui replay), scored without an expert path (progress is then flagged unavailable).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from networks.errors import UserError
from networks.lanemap import LaneMap
from networks.routes import edge_graph, route_lanes
from sumo_bridge.controlled import params_for_size
from sumo_bridge.external import ExternalVehicle, Pose, detach, place
from sumo_bridge.history import AgentHistory
from sumo_bridge.session import SessionConfig, SumoSession
from sumo_bridge.states import VehicleStates
from sumo_bridge.vehicle import VehicleParams

from ..closed_loop import Stage
from ..scene import EGO_ID
from .motion import ScriptedMotion
from .road import import_xodr
from .script import Script, read_script

EGO_TYPE, SCRIPT_TYPE = "scenario.ego", "scenario.scripted"
DEFAULT_DURATION_S = 20.0  # a file without a SimulationTime stop trigger


@dataclass
class Prepared:
    script: Script
    net: Path
    offset: tuple[float, float]
    lanemap: LaneMap
    route_edges: list[str]
    params: VehicleParams
    start: tuple[float, float, float, float]  # ego box centre x, y, heading, speed (net frame)


def _ego_params(length: float, width: float) -> VehicleParams:
    ref = VehicleParams()
    if abs(length - ref.length) < 1e-3 and abs(width - ref.width) < 1e-3:
        return ref  # the bench's own ego, bit for bit
    return params_for_size(length, width)


def _edge(lm: LaneMap, x: float, y: float, h: float | None) -> int:
    """The normal edge under a point (-1: none)."""
    lane = int(lm.match(np.array([[x, y]]), None if h is None else np.array([h]))[0])
    while lane >= 0 and lm.is_internal[lane] and lm.successors[lane].size:
        lane = int(lm.successors[lane][0])
    return int(lm.edge_of[lane]) if lane >= 0 and not lm.is_internal[lane] else -1


def _connect(graph: dict[int, set[int]], a: int, b: int) -> list[int] | None:
    """The fewest-edge path a..b over the edge graph (breadth first)."""
    prev, frontier = {a: a}, [a]
    while frontier and b not in prev:
        nxt = []
        for e in frontier:
            for f in sorted(graph.get(e, ())):
                if f not in prev:
                    prev[f] = e
                    nxt.append(f)
        frontier = nxt
    if b not in prev:
        return None
    path = [b]
    while path[-1] != a:
        path.append(prev[path[-1]])
    return path[::-1]


def ego_route(lm: LaneMap, waypoints: list[tuple[float, float, float]], start: tuple[float, float, float]) -> list[str]:
    """Route edges through the waypoints (net frame); without waypoints, the straightest road ahead."""
    first = _edge(lm, *start)
    if first < 0:
        raise UserError(f"the ego's initial position ({start[0]:.1f}, {start[1]:.1f}) is on no lane of the road")
    edges = [first]
    graph = edge_graph(lm)
    for x, y, h in waypoints:
        e = _edge(lm, x, y, h)
        if e < 0 or e == edges[-1]:
            continue
        path = _connect(graph, edges[-1], e)
        if path is None:
            raise UserError(f"the ego's route waypoint ({x:.1f}, {y:.1f}) cannot be reached on the road")
        edges += path[1:]
    if len(edges) == 1:  # no waypoints ahead: follow the road
        lanes = lm.route_path(int(lm.lanes_of(lm.edge_ids[first])[0]), 5000.0)
        for lane in lanes:
            e = int(lm.edge_of[lane])
            if not lm.is_internal[lane] and e != edges[-1]:
                edges.append(e)
    return [lm.edge_ids[e] for e in edges]


def prepare(path: str | Path) -> Prepared:
    """Read the file, import its road, place the ego and its route (every check before SUMO starts)."""
    script = read_script(path)
    if not script.road.is_file():
        raise UserError(f"the road {script.road} of {script.path} does not exist")
    net, offset = import_xodr(script.road)
    lm = LaneMap.from_net(net)
    ego = script.entities[script.ego]
    mine = script.of(script.ego)
    tele = [a for a in mine if a.kind == "teleport" and a.t == 0.0]
    if not tele:
        raise UserError(f"{script.path}: the ego {script.ego} has no initial position (Init TeleportAction)")
    p = tele[0].data["pose"]
    cx, cy = ego.center
    c, s = np.cos(p.h), np.sin(p.h)
    x, y = p.x + offset[0] + c * cx - s * cy, p.y + offset[1] + s * cx + c * cy
    speed = next((a.data["target"] for a in mine if a.kind == "speed" and a.t == 0.0), 0.0)
    route = next((a for a in mine if a.kind == "route"), None)
    wps = [(w.x + offset[0], w.y + offset[1], w.h) for w in route.data["waypoints"]] if route else []
    edges = ego_route(lm, wps, (x, y, p.h))
    return Prepared(script, net, offset, lm, edges, _ego_params(ego.length, ego.width), (x, y, p.h, float(speed)))


class ScriptedTraffic:
    """An Agent for ClosedLoop: every scripted vehicle, placed at its scripted pose each step.

    `vehicle_id` is the adversary's (the exporter's role property), so the run log gives it that role."""

    def __init__(self, session: SumoSession, prep: Prepared, dt: float):
        self.api, self.dt, self.lm = session.api, dt, prep.lanemap
        s = prep.script
        self.motions = {n: ScriptedMotion(e, s.of(n), prep.lanemap, dt, prep.offset)
                        for n, e in s.entities.items() if n != s.ego}
        self.size = {n: (e.length, e.width) for n, e in s.entities.items()}
        adv = [n for n, e in s.entities.items() if e.role == "adversary"]
        self.vehicle_id = adv[0] if adv else None
        self.events: list[dict] = []
        self.ego = s.ego
        self._in: set[str] = set()
        self._states: VehicleStates | None = None
        self._fallback_edge = next(e for e in prep.lanemap.edge_ids if not e.startswith(":"))

    def _lane_of(self, name: str) -> int:
        st = self._states
        vid = EGO_ID if name == self.ego else name
        if st is None or vid not in st.ids:
            return -1
        r = st.row(vid)
        return int(self.lm.match(np.array([[st.x[r], st.y[r]]]), np.array([st.heading[r]]))[0])

    def _add(self, name: str, pose: tuple[float, float, float, float]) -> None:
        v = self.api.vehicle
        e = _edge(self.lm, pose[0], pose[1], pose[2])
        edge = self.lm.edge_ids[e] if e >= 0 else self._fallback_edge
        rid = f"scenario.route.{name}"
        self.api.route.add(rid, [edge])
        v.add(name, rid, typeID=SCRIPT_TYPE, depart="now", departSpeed=f"{max(pose[3], 0.0):.4f}")
        length, width = self.size[name]
        v.setLength(name, length)
        v.setWidth(name, width)
        detach(self.api, name)
        self._in.add(name)

    def move(self, t: float) -> None:
        """Every scripted vehicle to its pose at time t (added when it appears, removed when it goes)."""
        for name, motion in self.motions.items():
            pose = motion.step(t, self._lane_of)
            if pose is None:
                if name in self._in:
                    if name in self.api.vehicle.getIDList():
                        self.api.vehicle.remove(name)
                    self._in.discard(name)
                continue
            if name not in self._in:
                self._add(name, pose)
            place(self.api, name, Pose(pose[0], pose[1], pose[2], pose[3]), self.size[name][0])

    # ---- Agent ---------------------------------------------------------------------------------
    def overwrite(self, states: VehicleStates) -> None:
        pass  # SUMO's echo of a placed pose is the scripted pose

    def act(self, k: int, states: VehicleStates, history: AgentHistory) -> None:
        self._states = states
        self.move(round((k + 1) * self.dt, 9))  # the pose each must hold after this SUMO step

    def extras(self, steps: int) -> dict[str, np.ndarray]:
        return {}


def _types(api, prep: Prepared) -> None:
    t = api.vehicletype
    for tid in (EGO_TYPE, SCRIPT_TYPE):
        t.copy("DEFAULT_VEHTYPE", tid)
        t.setSpeedDeviation(tid, 0.0)
        t.setImperfection(tid, 0.0)
        t.setSpeedFactor(tid, 3.0)  # a scripted departure speed above the edge's limit is not refused
        t.setMaxSpeed(tid, 100.0)
    t.setLength(EGO_TYPE, prep.params.length)
    t.setWidth(EGO_TYPE, prep.params.width)


@dataclass
class ScriptWorld:
    """An OpenSCENARIO file as the closed loop's world (scenarios.closed_loop.World): its road, the ego at its
    initial pose and speed, the scripted vehicles as an agent; no expert (progress is flagged unavailable)."""

    prep: Prepared
    file: Path
    warnings: list[str] = field(default_factory=list)

    @classmethod
    def of(cls, path: str | Path) -> "ScriptWorld":
        return cls(prepare(path), Path(path).resolve())

    @property
    def seed(self) -> int:
        return int(float(self.prep.script.parameters.get("Seed", 0) or 0))

    @property
    def duration(self) -> float:
        d = self.prep.script.duration
        return d if d is not None else DEFAULT_DURATION_S

    @property
    def stop_on_collision(self) -> bool:
        return self.prep.script.stop_on_collision

    @property
    def lanemap(self) -> LaneMap:
        return self.prep.lanemap

    def start(self, external: bool, fcd_path: Path | None = None, gui: bool = False,
              work_dir: Path | None = None) -> Stage:
        prep = self.prep
        if not external or gui:
            raise ValueError("a scenario replay runs headless with a planner driving the ego")
        session = SumoSession(SessionConfig(net_path=prep.net, seed=self.seed, fcd_path=fcd_path))
        session.start()
        try:
            api, lm, dt = session.api, prep.lanemap, session.config.step_length
            _types(api, prep)
            api.route.add("scenario.route.ego", prep.route_edges)
            ego = ExternalVehicle(api, EGO_ID, "scenario.route.ego", EGO_TYPE, prep.params, lm)
            x, y, h, v = prep.start
            api.vehicle.add(EGO_ID, "scenario.route.ego", typeID=EGO_TYPE, depart="now", departSpeed=f"{v:.4f}")
            ego.detach(EGO_ID)
            traffic = ScriptedTraffic(session, prep, dt)
            place(api, EGO_ID, Pose(x, y, h, v), prep.params.length)
            traffic.move(0.0)
            session.step()  # everyone at their t = 0 pose for the loop's first read
        except BaseException:
            session.close()
            raise
        return Stage(session, ego, lm, prep.net, prep.route_edges, route_lanes(lm, prep.route_edges), prep.params,
                     agents=(traffic,))

    def expert(self, progress: bool) -> None:
        return None

    def describe(self) -> dict:
        prep, script = self.prep, self.prep.script
        return {"scenario": {"network": str(script.road), "file": str(self.file), "seed": self.seed,
                             "duration": self.duration},
                "road": str(script.road), "net_path": str(prep.net), "net_offset": list(prep.offset),
                "route_edges": prep.route_edges, "seed": self.seed, "duration": self.duration,
                "stop_on_collision": script.stop_on_collision, "ego_entity": script.ego}

    def label(self) -> str:
        return self.file.stem
