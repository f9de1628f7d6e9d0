"""A run directory as DIR/scenario.xosc (OpenSCENARIO 1.2, written by scenariogeneration) + DIR/road.xodr.

What the file holds (docs/scenarios.md):
- entities: `ego`, the adversary and the chosen background vehicles by their SUMO ids, each a car with its
  bounding box; the reference point is the box centre (BoundingBox centre 0, 0), the frame of the run log;
- Init: the ego's pose and speed and its route (one WorldPosition waypoint per route edge); every
  other vehicle present at t = 0 teleported to its first pose at its speed;
- one maneuver group per scripted vehicle: its driven trajectory as a FollowTrajectoryAction, a
  Polyline with one vertex per recorded step, timing absolute (a vertex's time is simulation time);
  a vehicle that enters later is added (AddEntityAction) at its first vertex, one that leaves is
  deleted (DeleteEntityAction) a step after its last;
- the stop trigger: the run's duration as SimulationTime, and the ego's collision when that ended it.
Positions are in road.xodr's inertial frame = the SUMO net's frame; the net's netOffset is declared as
the parameters NetOffsetX / NetOffsetY (docs/scenarios.md, Frames).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from networks.errors import UserError
from networks.files import load_json
from networks.lanemap import LaneMap
from sumo_bridge.controlled import params_for_size
from sumo_bridge.runlog import ROLE_ADVERSARY, ROLE_BACKGROUND, ROLE_EGO, RunLog
from sumo_bridge.vehicle import VehicleParams

from .road import net_offset, write_xodr

BACKGROUND_MODES = ("all", "near", "none")
NEAR_RADIUS_M = 100.0  # `near`: background vehicles that come this close to the ego at some step
XOSC, XODR = "scenario.xosc", "road.xodr"
HEIGHT_M = 1.5
OSC_MINOR = 2  # OpenSCENARIO 1.2
ROLE_NAMES = {ROLE_EGO: "ego", ROLE_ADVERSARY: "adversary", ROLE_BACKGROUND: "background"}
EGO_ENTITY = "ego"


@dataclass
class Exported:
    xosc: Path
    xodr: Path
    entities: list[str]  # every entity, the ego first


def near_ego(log: RunLog, radius: float) -> np.ndarray:
    """[N] bool: agents whose box centre comes within `radius` m of the ego's at some common step."""
    e = log.ego_index
    d = np.hypot(log.x - log.x[:, e:e + 1], log.y - log.y[:, e:e + 1])
    return np.nanmin(np.where(np.isfinite(d), d, np.inf), axis=0) <= radius


def chosen_agents(log: RunLog, background: str, radius: float = NEAR_RADIUS_M) -> list[int]:
    """Columns to export: the ego, the adversary, and the background `background` asks for."""
    if background not in BACKGROUND_MODES:
        raise UserError(f"--background {background}: expected one of {', '.join(BACKGROUND_MODES)}")
    keep = log.role != ROLE_BACKGROUND
    if background == "all":
        keep = np.ones_like(keep)
    elif background == "near":
        keep |= near_ego(log, radius)
    keep &= np.isfinite(log.x).sum(axis=0) >= 2  # a trajectory needs two vertices
    keep[log.ego_index] = True
    cols = list(np.flatnonzero(keep))
    return sorted(cols, key=lambda i: (int(log.role[i]), i))


def _vehicle(xosc, name: str, length: float, width: float, params: VehicleParams | None, role: str):
    """A car entity with its box around the reference point (the box centre) and axles from `params`."""
    p = params if params is not None else params_for_size(length, width)
    bb = xosc.BoundingBox(width, length, HEIGHT_M, 0.0, 0.0, 0.5 * HEIGHT_M)
    rear = xosc.Axle(p.max_steer, 0.7, 0.85 * width, -p.center_offset, 0.35)
    front = xosc.Axle(p.max_steer, 0.7, 0.85 * width, p.wheelbase - p.center_offset, 0.35)
    car = xosc.Vehicle(name, xosc.VehicleCategory.car, bb, front, rear, 70.0, p.max_accel, p.max_decel)
    car.add_property("sumo_bridge.role", role)
    return car


def _pose(xosc, x: float, y: float, h: float):
    return xosc.WorldPosition(round(float(x), 3), round(float(y), 3), 0.0, round(float(h), 5))


def _time_trigger(xosc, name: str, t: float):
    return xosc.ValueTrigger(name, 0.0, xosc.ConditionEdge.none,
                             xosc.SimulationTimeCondition(round(float(t), 3), xosc.Rule.greaterOrEqual))


def _route_waypoints(result: dict, log: RunLog, lanemap: LaneMap) -> list[tuple[float, float, float]]:
    """The ego's start, then the middle of its lane (or the nearest lane index) on each later route edge."""
    e = log.ego_index
    pts = [(float(log.x[0, e]), float(log.y[0, e]), float(log.heading[0, e]))]
    cfg = result.get("config", {})
    edges = list(cfg.get("route_edges") or [])
    ego = cfg.get("ego", {})
    lane_no = int(ego.get("lane", 0))
    start = edges.index(ego["edge"]) if ego.get("edge") in edges else 0
    for edge in edges[start + 1:]:
        if edge not in lanemap.edge_index:
            continue
        lanes = lanemap.lanes_of(edge)
        lane = int(lanes[np.argmin(np.abs(lanemap.lane_index[lanes] - lane_no))])
        s = np.array([0.5 * lanemap.length[lane]])
        xy, h = lanemap.to_xy(np.array([lane]), s, np.zeros(1))
        pts.append((float(xy[0, 0]), float(xy[0, 1]), float(np.asarray(h).ravel()[0])))
    return pts


def build_scenario(result: dict, log: RunLog, lanemap: LaneMap, road_file: str, offset: tuple[float, float],
                   background: str = "near", radius: float = NEAR_RADIUS_M, description: str = ""):
    """The scenariogeneration Scenario of one run (pure: nothing is written)."""
    from scenariogeneration import xosc  # noqa: PLC0415

    cols = chosen_agents(log, background, radius)
    e = log.ego_index
    names = {i: (EGO_ENTITY if i == e else str(log.agent_ids[i])) for i in cols}
    params = xosc.ParameterDeclarations()
    for key, value in (("NetOffsetX", offset[0]), ("NetOffsetY", offset[1]), ("StepLength", log.dt)):
        params.add_parameter(xosc.Parameter(key, xosc.ParameterType.double, f"{value:g}"))
    seed = int(result.get("config", {}).get("scenario", {}).get("seed", 0))
    params.add_parameter(xosc.Parameter("Seed", xosc.ParameterType.int, str(seed)))

    entities = xosc.Entities()
    init = xosc.Init()
    story = xosc.Story("run")
    act = xosc.Act("run", _time_trigger(xosc, "act_start", 0.0))
    step = xosc.TransitionDynamics(xosc.DynamicsShapes.step, xosc.DynamicsDimension.time, 0.0)
    T = log.num_steps
    for i in cols:
        name, role = names[i], ROLE_NAMES[int(log.role[i])]
        entities.add_scenario_object(name, _vehicle(xosc, name, float(log.length[i]), float(log.width[i]),
                                                    log.ego_params if i == e else None, role))
        ok = np.flatnonzero(np.isfinite(log.x[:, i]))
        first, last = int(ok[0]), int(ok[-1])
        if i == e:
            init.add_init_action(name, xosc.TeleportAction(_pose(xosc, log.x[0, e], log.y[0, e], log.heading[0, e])))
            init.add_init_action(name, xosc.AbsoluteSpeedAction(round(float(log.speed[0, e]), 3), step))
            route = xosc.Route("ego_route")
            for x, y, h in _route_waypoints(result, log, lanemap):
                route.add_waypoint(_pose(xosc, x, y, h), xosc.RouteStrategy.shortest)
            init.add_init_action(name, xosc.AssignRouteAction(route))
            continue
        start = _pose(xosc, log.x[first, i], log.y[first, i], log.heading[first, i])
        group = xosc.ManeuverGroup(f"{name}_group")
        group.add_actor(name)
        maneuver = xosc.Maneuver(f"{name}_maneuver")
        if first == 0:
            init.add_init_action(name, xosc.TeleportAction(start))
            init.add_init_action(name, xosc.AbsoluteSpeedAction(round(float(log.speed[0, i]), 3), step))
        else:
            add = xosc.Event(f"{name}_add", xosc.Priority.parallel)
            add.add_action(f"{name}_add", xosc.AddEntityAction(name, start))
            add.add_trigger(_time_trigger(xosc, f"{name}_add_at", log.t[first]))
            maneuver.add_event(add)
        seg = ok[(ok >= first) & (ok <= last)]
        shape = xosc.Polyline([round(float(log.t[k]), 3) for k in seg],
                              [_pose(xosc, log.x[k, i], log.y[k, i], log.heading[k, i]) for k in seg])
        traj = xosc.Trajectory(f"{name}_driven", False)
        traj.add_shape(shape)
        follow = xosc.FollowTrajectoryAction(traj, xosc.FollowingMode.position, xosc.ReferenceContext.absolute,
                                             1.0, 0.0)
        drive = xosc.Event(f"{name}_trajectory", xosc.Priority.parallel)
        drive.add_action(f"{name}_follow", follow)
        drive.add_trigger(_time_trigger(xosc, f"{name}_trajectory_at", log.t[first]))
        maneuver.add_event(drive)
        if last < T - 1:
            gone = xosc.Event(f"{name}_delete", xosc.Priority.parallel)
            gone.add_action(f"{name}_delete", xosc.DeleteEntityAction(name))
            gone.add_trigger(_time_trigger(xosc, f"{name}_delete_at", log.t[last] + log.dt))
            maneuver.add_event(gone)
        group.add_maneuver(maneuver)
        act.add_maneuver_group(group)
    if not act.maneuvergroup:  # the ego alone (--background none, no adversary): an Act needs a ManeuverGroup
        group = xosc.ManeuverGroup("ego_group")
        group.add_actor(names[e])
        act.add_maneuver_group(group)
    story.add_act(act)

    stop = xosc.ConditionGroup()
    stop.add_condition(_time_trigger(xosc, "duration", T * log.dt))
    trigger = xosc.Trigger("stop")
    trigger.add_conditiongroup(stop)
    if result.get("end_reason") == "collision":
        hit = xosc.ConditionGroup()
        hit.add_condition(xosc.EntityTrigger("ego_collision", 0.0, xosc.ConditionEdge.none,
                                             xosc.CollisionCondition(xosc.ObjectType.vehicle), EGO_ENTITY))
        trigger.add_conditiongroup(hit)
    board = xosc.StoryBoard(init, trigger)
    board.add_story(story)
    scenario = xosc.Scenario(description or "sumo-bridge run", "sumo-bridge", params, entities, board,
                             xosc.RoadNetwork(road_file), xosc.Catalog(), osc_minor_version=OSC_MINOR)
    return scenario, [names[i] for i in cols]


def export_run(run_dir: str | Path, out_dir: str | Path, background: str = "near",
               radius: float = NEAR_RADIUS_M) -> Exported:
    """Write OUT/scenario.xosc and OUT/road.xodr for one run directory (result.json + runlog.npz)."""
    run = Path(run_dir)
    hint = "give a run directory (OUT/<run-id>/ of `sumo-bridge run`, or runs/<job>/adv of a stress batch)"
    if not (run / "result.json").is_file():
        raise UserError(f"{run} is not a run directory (no result.json); {hint}")
    result = load_json(run / "result.json", "run result", hint)
    if not isinstance(result, dict):
        raise UserError(f"run result {run / 'result.json'} is not a JSON object; {hint}")
    log = RunLog.load(run / "runlog.npz")
    from ..render.data import run_network  # noqa: PLC0415 - the render package imports matplotlib

    net = run_network(result, run / "result.json")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    xodr = write_xodr(net, out / XODR)
    mode = result.get("mode", "")
    what = f"sumo-bridge run {run.parent.name}/{run.name}" if mode else f"sumo-bridge run {run.name}"
    desc = (f"{what}; positions: road.xodr inertial frame = SUMO net frame (netOffset in NetOffsetX/Y), "
            f"reference point = bounding-box centre")
    scenario, names = build_scenario(result, log, LaneMap.from_net(net), XODR, net_offset(net), background,
                                     radius, desc)
    try:
        scenario.write_xml(str(out / XOSC))
    except OSError as err:
        raise UserError(f"cannot write {out / XOSC}: {err.strerror or err}") from None
    return Exported(out / XOSC, xodr, names)
