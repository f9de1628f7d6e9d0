"""Reading an .xosc into the subset the replay drives: entities, timed actions, stop conditions.

Supported (docs/scenarios.md): WorldPosition; Init TeleportAction, SpeedAction with AbsoluteTargetSpeed,
AssignRouteAction (the ego's route); in the story PrivateActions SpeedAction (AbsoluteTargetSpeed,
step / linear / cubic / sinusoidal over time or rate), LaneChangeAction (AbsoluteTargetLane, an OpenDRIVE
lane id, or RelativeTargetLane), FollowTrajectoryAction (an inline Polyline with timing), and the
GlobalAction EntityAction Add/Delete; start triggers SimulationTimeCondition; storyboard stop triggers
SimulationTimeCondition and the ego's CollisionCondition. Anything else is collected by name and refused
on one line (UserError, exit 2), so a scenario is never replayed with part of it silently dropped.
EnvironmentAction is ignored (weather does not move vehicles). `$Name` attribute values take the
file's ParameterDeclarations.

Every number is checked where it is read (networks.bounds.Bound, naming the element and attribute): finite,
and within what the replay can do (a stop trigger within a run's duration bound, sizes of a vehicle, a
`Seed` parameter SUMO takes). OpenSCENARIO 1.0 to 1.3 is read; another revision is refused, since its
elements may mean what this reader does not know.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from networks.bounds import DURATION_S, SEED, Bound
from networks.errors import UserError
from networks.files import check_xml, reading

WHAT, HINT = "OpenSCENARIO file", "give an OpenSCENARIO 1.x .xosc (e.g. one written by `sumo-bridge export`)"
EGO_NAMES = ("ego", "hero")
REV_MINOR = ("0", "1", "2", "3")  # the OpenSCENARIO 1.x revisions this reader knows

FINITE = Bound()
COORD = Bound(-1e8, 1e8)  # m: any projected frame, UTM included
ANGLE = Bound(-1e3, 1e3)  # rad
TIME = Bound(0.0, DURATION_S.high)  # s: a trigger's time or delay
RELATIVE_TIME = Bound(-DURATION_S.high, DURATION_S.high)  # s: a trajectory's vertex times and offset
SPEED = Bound(0.0, 150.0)  # m/s
RATE = Bound(0.0, 1e4)  # a dynamics' duration (s), distance (m) or rate
LENGTH, WIDTH = Bound(0.0, 100.0, above=True), Bound(0.0, 20.0, above=True)  # m, a vehicle's box
CENTRE = Bound(-100.0, 100.0)  # m, the box centre from the reference point
LANE = Bound(-1000, 1000)  # an OpenDRIVE lane id, or lanes to move by
LANE_OFFSET = Bound(-50.0, 50.0)  # m
SCALE = Bound(0.0, 1e6, above=True)


@dataclass(frozen=True)
class Pose:
    """An entity's reference point in the OpenDRIVE frame; heading in rad (0 = +x, counter-clockwise)."""

    x: float
    y: float
    h: float


@dataclass
class Entity:
    name: str
    length: float
    width: float
    center: tuple[float, float] = (0.0, 0.0)  # box centre relative to the reference point, vehicle frame
    role: str = ""  # the sumo_bridge.role property, when the exporter wrote it


@dataclass
class Action:
    """One timed action of one entity. kind: teleport, speed, lane_change, trajectory, add, delete, route."""

    kind: str
    entity: str
    t: float  # s, when it starts
    data: dict = field(default_factory=dict)


@dataclass
class Script:
    path: Path
    road: Path  # the RoadNetwork LogicFile (.xodr), resolved next to the .xosc
    entities: dict[str, Entity]
    ego: str
    actions: list[Action]
    duration: float | None  # SimulationTime stop trigger
    stop_on_collision: bool
    parameters: dict[str, str]

    def of(self, name: str) -> list[Action]:
        return sorted((a for a in self.actions if a.entity == name), key=lambda a: a.t)


class _Reader:
    def __init__(self, path: Path, params: dict[str, str]):
        self.path, self.params = path, params
        self.unsupported: list[str] = []

    def val(self, el: ET.Element, attr: str, default: str | None = None) -> str:
        v = el.get(attr, default)
        if v is None:
            raise UserError(f"{WHAT} {self.path}: <{el.tag}> lacks {attr}")
        if v.startswith("$"):
            if v[1:] not in self.params:
                raise UserError(f"{WHAT} {self.path}: <{el.tag}> {attr}={v} names no declared parameter")
            v = self.params[v[1:]]
        return v

    def num(self, el: ET.Element, attr: str, default: float | None = None, bound: Bound = FINITE) -> float:
        """The attribute as a number within `bound` (finite, at least), else one line naming it."""
        text = self.val(el, attr, None if default is None else str(default))
        try:
            value = float(text)
        except ValueError:
            raise UserError(f"{WHAT} {self.path}: <{el.tag}> {attr} is not a number") from None
        why = bound.problem(value)
        if why is not None:
            raise UserError(f"{WHAT} {self.path}: <{el.tag}> {attr} = {text} {why}")
        return value

    def refuse(self, what: str) -> None:
        if what not in self.unsupported:
            self.unsupported.append(what)

    def position(self, parent: ET.Element | None, where: str) -> Pose | None:
        pos = parent.find("Position") if parent is not None else None
        if pos is None or not len(pos):
            self.refuse(f"{where} without a Position")
            return None
        world = pos.find("WorldPosition")
        if world is None:
            self.refuse(f"{pos[0].tag} (only WorldPosition)")
            return None
        return Pose(self.num(world, "x", bound=COORD), self.num(world, "y", bound=COORD),
                    self.num(world, "h", 0.0, ANGLE))

    def start_time(self, trigger: ET.Element | None, where: str) -> float:
        """When a start trigger of SimulationTime conditions fires (0 without one): all conditions of a group
        (the latest), any group (the earliest)."""
        if trigger is None or not len(trigger):
            return 0.0
        groups = []
        for group in trigger.findall("ConditionGroup"):
            times = []
            for cond in group.findall("Condition"):
                sim = cond.find("ByValueCondition/SimulationTimeCondition")
                if sim is None:
                    self.refuse(f"{where} {_condition_kind(cond)}")
                    continue
                times.append(self.num(sim, "value", bound=TIME) + self.num(cond, "delay", 0.0, TIME))
            if times:
                groups.append(max(times))
        return min(groups) if groups else 0.0

    def dynamics(self, el: ET.Element | None, where: str) -> dict:
        if el is None:
            return {"shape": "step", "dimension": "time", "value": 0.0}
        shape, dim = self.val(el, "dynamicsShape"), self.val(el, "dynamicsDimension")
        if dim not in ("time", "rate") or (dim == "rate" and shape != "linear"):
            self.refuse(f"{where} dynamics {shape}/{dim}")
        return {"shape": shape, "dimension": dim, "value": self.num(el, "value", bound=RATE)}

    def private(self, pa: ET.Element, entity: str, t: float, init: bool) -> list[Action]:
        """Actions of one <PrivateAction>."""
        child = pa[0] if len(pa) else None
        tag = child.tag if child is not None else "PrivateAction"
        if tag == "TeleportAction":
            pose = self.position(child, "TeleportAction")
            return [Action("teleport", entity, t, {"pose": pose})] if pose else []
        if tag == "LongitudinalAction":
            sa = child.find("SpeedAction")
            target = sa.find("SpeedActionTarget/AbsoluteTargetSpeed") if sa is not None else None
            if target is None:
                inner = child[0].tag if len(child) else "LongitudinalAction"
                rel = sa is not None and sa.find("SpeedActionTarget/RelativeTargetSpeed") is not None
                self.refuse("SpeedAction RelativeTargetSpeed" if rel else inner)
                return []
            dyn = self.dynamics(sa.find("SpeedActionDynamics"), "SpeedAction")
            return [Action("speed", entity, t, {"target": self.num(target, "value", bound=SPEED), **dyn})]
        if tag == "LateralAction" and child.find("LaneChangeAction") is not None:
            lc = child.find("LaneChangeAction")
            dyn = self.dynamics(lc.find("LaneChangeActionDynamics"), "LaneChangeAction")
            absolute = lc.find("LaneChangeTarget/AbsoluteTargetLane")
            relative = lc.find("LaneChangeTarget/RelativeTargetLane")
            data = {**dyn, "offset": self.num(lc, "targetLaneOffset", 0.0, LANE_OFFSET)}
            if absolute is not None:
                data["lane"] = int(self.num(absolute, "value", bound=LANE))
            elif relative is not None:
                data.update(relative=int(self.num(relative, "value", bound=LANE)), ref=self.val(relative, "entityRef"))
            else:
                self.refuse("LaneChangeAction without a target lane")
                return []
            return [Action("lane_change", entity, t, data)]
        if tag == "RoutingAction" and child.find("AssignRouteAction/Route") is not None:
            route = child.find("AssignRouteAction/Route")
            pts = [self.position(wp, "Waypoint") for wp in route.findall("Waypoint")]
            return [Action("route", entity, t, {"waypoints": [p for p in pts if p is not None]})]
        if tag == "RoutingAction" and child.find("FollowTrajectoryAction") is not None and not init:
            return self.trajectory(child.find("FollowTrajectoryAction"), entity, t)
        inner = child[0].tag if child is not None and len(child) else tag
        self.refuse(inner if tag in ("LateralAction", "RoutingAction", "LongitudinalAction") else tag)
        return []

    def trajectory(self, fta: ET.Element, entity: str, t: float) -> list[Action]:
        traj = fta.find("TrajectoryRef/Trajectory")
        traj = traj if traj is not None else fta.find("Trajectory")
        if traj is None:
            self.refuse("FollowTrajectoryAction with a CatalogReference")
            return []
        poly = traj.find("Shape/Polyline")
        if poly is None:
            shape = traj.find("Shape")
            self.refuse(f"trajectory shape {shape[0].tag if shape is not None and len(shape) else '?'}")
            return []
        timing = fta.find("TimeReference/Timing")
        if timing is None:
            self.refuse("FollowTrajectoryAction without timing")
            return []
        scale, offset = self.num(timing, "scale", 1.0, SCALE), self.num(timing, "offset", 0.0, RELATIVE_TIME)
        base = 0.0 if self.val(timing, "domainAbsoluteRelative") == "absolute" else t
        times, poses = [], []
        for v in poly.findall("Vertex"):
            pose = self.position(v, "Vertex")
            if pose is None:
                continue
            times.append(base + self.num(v, "time", bound=RELATIVE_TIME) * scale + offset)
            poses.append(pose)
        if len(poses) < 2:
            self.refuse("Polyline with fewer than two timed vertices")
            return []
        return [Action("trajectory", entity, t, {"t": times, "poses": poses})]


def _condition_kind(cond: ET.Element) -> str:
    """The innermost condition element's name (e.g. ReachPositionCondition), for the refusal line."""
    kinds = [c.tag for c in cond.iter() if c.tag.endswith("Condition") and c.tag not in
             ("Condition", "ByValueCondition", "ByEntityCondition", "EntityCondition")]
    return kinds[-1] if kinds else "?"


def _entity(r: _Reader, obj: ET.Element) -> Entity | None:
    name = r.val(obj, "name")
    veh = obj.find("Vehicle")
    if veh is None:
        r.refuse(f"entity {obj[0].tag if len(obj) else '?'} (only Vehicle)")
        return None
    box = veh.find("BoundingBox")
    dims = box.find("Dimensions") if box is not None else None
    if dims is None:  # its size is what the replay places and what collisions are computed with
        lacks = "BoundingBox" if box is None else "BoundingBox Dimensions"
        raise UserError(f"{WHAT} {r.path}: vehicle {name} has no {lacks} (its length and width)")
    centre = box.find("Center")
    role = next((r.val(p, "value") for p in veh.iter("Property") if p.get("name") == "sumo_bridge.role"), "")
    return Entity(name, r.num(dims, "length", bound=LENGTH), r.num(dims, "width", bound=WIDTH),
                  (r.num(centre, "x", 0.0, CENTRE), r.num(centre, "y", 0.0, CENTRE)) if centre is not None
                  else (0.0, 0.0), role)


def _ego(entities: dict[str, Entity]) -> str:
    """The entity the planner drives: the exporter's role, else one named ego / hero, else the first."""
    for e in entities.values():
        if e.role == "ego":
            return e.name
    for e in entities.values():
        if e.name.lower() in EGO_NAMES:
            return e.name
    return next(iter(entities))


def _stop(r: _Reader, board: ET.Element, ego: str) -> tuple[float | None, bool]:
    duration, collision = None, False
    for cond in board.findall("StopTrigger/ConditionGroup/Condition"):
        sim = cond.find("ByValueCondition/SimulationTimeCondition")
        hit = cond.find("ByEntityCondition/EntityCondition/CollisionCondition")
        if sim is not None:
            value = r.num(sim, "value", bound=TIME) + r.num(cond, "delay", 0.0, TIME)
            duration = value if duration is None else min(duration, value)
        elif hit is not None:
            who = [r.val(e, "entityRef") for e in cond.findall("ByEntityCondition/TriggeringEntities/EntityRef")]
            if who and who != [ego]:
                r.refuse("stop trigger CollisionCondition of an entity other than the ego")
            collision = True
        else:
            r.refuse(f"stop trigger {_condition_kind(cond)}")
    return duration, collision


def read_script(path: str | Path) -> Script:
    """The supported content of an .xosc; unsupported actions are one UserError line naming them."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{WHAT} not found: {path}")
    check_xml(path, "OpenSCENARIO", WHAT, HINT)
    with reading(path, WHAT, HINT):
        root = ET.parse(path).getroot()
    header = root.find("FileHeader")
    if header is None or header.get("revMajor") != "1":
        raise UserError(f"{WHAT} {path} is not OpenSCENARIO 1.x (FileHeader revMajor)")
    if header.get("revMinor") not in REV_MINOR:
        raise UserError(f"{WHAT} {path} is OpenSCENARIO 1.{header.get('revMinor', '?')} (FileHeader revMinor); the "
                        f"replay reads 1.0 to 1.{REV_MINOR[-1]}, whose elements it knows")
    params = {p.get("name", ""): p.get("value", "") for p in root.iter("ParameterDeclaration")}
    r = _Reader(path, params)
    if "Seed" in params:  # SUMO's --seed (scenarios.openscenario.replay)
        try:
            SEED.check(f"{WHAT} {path}: parameter Seed", float(params["Seed"]))
        except ValueError:
            raise UserError(f"{WHAT} {path}: parameter Seed = {params['Seed']!r} is not a number") from None
    logic = root.find("RoadNetwork/LogicFile")
    if logic is None:
        raise UserError(f"{WHAT} {path} names no road (RoadNetwork/LogicFile)")
    road = (path.parent / r.val(logic, "filepath")).resolve()
    if road.suffix.lower() != ".xodr":
        raise UserError(f"{WHAT} {path}: its road {road.name} is not an OpenDRIVE .xodr file")
    entities = {}
    for obj in root.findall("Entities/ScenarioObject"):
        ent = _entity(r, obj)
        if ent is not None:
            entities[ent.name] = ent
    if not entities:
        raise UserError(f"{WHAT} {path} has no vehicle entity")
    ego = _ego(entities)
    board = root.find("Storyboard")
    if board is None:
        raise UserError(f"{WHAT} {path} has no Storyboard")
    actions: list[Action] = []
    for priv in board.findall("Init/Actions/Private"):
        for pa in priv.findall("PrivateAction"):
            actions += r.private(pa, r.val(priv, "entityRef"), 0.0, init=True)
    for ga in board.findall("Init/Actions/GlobalAction"):
        if ga.find("EnvironmentAction") is None:
            r.refuse(f"Init {ga[0].tag if len(ga) else 'GlobalAction'}")
    for act in board.findall("Story/Act"):
        t_act = r.start_time(act.find("StartTrigger"), "Act start trigger")
        for group in act.findall("ManeuverGroup"):
            actors = [r.val(e, "entityRef") for e in group.findall("Actors/EntityRef")]
            for event in group.iter("Event"):
                # simulation time is absolute: an event fires at its own time, not before its act starts
                t = max(t_act, r.start_time(event.find("StartTrigger"), "Event start trigger"))
                for action in event.findall("Action"):
                    actions += _story_action(r, action, actors, t)
    duration, collision = _stop(r, board, ego)
    if duration is not None and DURATION_S.problem(duration) is not None:
        raise UserError(f"{WHAT} {path}: its stop trigger at {duration:g} s {DURATION_S.problem(duration)} "
                        "(simulated seconds of a run)")
    unknown = sorted({a.entity for a in actions} - set(entities))
    if unknown:
        raise UserError(f"{WHAT} {path}: actions name entities it does not declare: {', '.join(unknown)}")
    if r.unsupported:
        raise UserError(f"{WHAT} {path} uses what the replay does not support: {', '.join(r.unsupported)}")
    return Script(path, road, entities, ego, actions, duration, collision, params)


def _story_action(r: _Reader, action: ET.Element, actors: list[str], t: float) -> list[Action]:
    pa, ga = action.find("PrivateAction"), action.find("GlobalAction")
    if pa is not None:
        return [a for who in actors for a in r.private(pa, who, t, init=False)]
    ea = ga.find("EntityAction") if ga is not None else None
    if ea is not None and ea.find("AddEntityAction") is not None:
        pose = r.position(ea.find("AddEntityAction"), "AddEntityAction")
        return [Action("add", r.val(ea, "entityRef"), t, {"pose": pose})] if pose else []
    if ea is not None and ea.find("DeleteEntityAction") is not None:
        return [Action("delete", r.val(ea, "entityRef"), t)]
    if ga is not None and ga.find("EnvironmentAction") is not None:
        return []
    inner = ga[0].tag if ga is not None and len(ga) else (action[0].tag if len(action) else "Action")
    r.refuse(inner)
    return []
