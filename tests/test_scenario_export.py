"""OpenSCENARIO export and replay: schema-valid files, the road re-imported, a hand-written cut-in, bad input.

Real SUMO through libsumo throughout; the stress run exported is a short combined cut-in + brake.
"""
from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from networks.lanemap import LaneMap
from networks.presets import resolve_network
from scenarios.closed_loop import RunSetup, run
from scenarios.openscenario.replay import ScriptWorld
from scenarios.openscenario.road import import_xodr, write_xodr
from scenarios.openscenario.schema import ODR_XSD, OSC_XSD, schema_errors
from scenarios.openscenario.batch import stored_adv_runs
from sumo_bridge.runlog import ROLE_ADVERSARY, RunLog
from sumo_bridge_cli.main import main


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    """`stress --export all`: a 2 s combined cut-in + brake against IDM on the straight highway."""
    out = tmp_path_factory.mktemp("stress")
    assert main(["stress", "--scenarios", "combined-straight", "--duration", "2", "--planner", "idm",
                 "--workers", "1", "--export", "all", "-o", str(out), "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def adv_run(batch):
    """The batch's one Adv run directory, as the store has it."""
    (run,) = stored_adv_runs(batch, "all")
    return run.run_dir


@pytest.fixture(scope="module")
def exported(adv_run, tmp_path_factory):
    out = tmp_path_factory.mktemp("export")
    assert main(["export", str(adv_run), "-o", str(out), "--background", "all"]) == 0
    return out


@pytest.mark.slow
def test_exported_xosc_validates_against_the_openscenario_1_2_xsd(exported, adv_run, batch):
    xosc = exported / "scenario.xosc"
    assert schema_errors(xosc, OSC_XSD, engine="lxml") == []
    near = batch / "scenarios" / adv_run.parent.name / "scenario.xosc"  # smaller: xmlschema is slow
    assert schema_errors(near, OSC_XSD) == []  # xmlschema
    root = ET.parse(xosc).getroot()
    assert root.find("FileHeader").get("revMinor") == "2"
    log = RunLog.load(adv_run / "runlog.npz")
    adv = str(log.agent_ids[log.role == ROLE_ADVERSARY][0])
    names = {o.get("name") for o in root.iter("ScenarioObject")}
    assert {"ego", adv} <= names
    assert len(names) == int(np.isfinite(log.x).sum(axis=0).__ge__(2).sum())  # --background all: everyone
    polyline = next(t for t in root.iter("Trajectory") if t.get("name") == f"{adv}_driven").find("Shape/Polyline")
    assert len(polyline.findall("Vertex")) == log.num_steps
    # a file that breaks the schema is caught (the check can fail)
    root.find("FileHeader").attrib.pop("author")
    broken = exported / "broken.xosc"
    ET.ElementTree(root).write(broken)
    assert schema_errors(broken, OSC_XSD)


@pytest.mark.slow
def test_road_xodr_validates_and_reimports_with_the_same_lanes(exported, adv_run):
    xodr = exported / "road.xodr"
    assert schema_errors(xodr, ODR_XSD) == []  # OpenDRIVE 1.4 from netconvert passes the 1.7 core XSD
    src = LaneMap.from_net(json.loads((adv_run / "result.json").read_text())["config"]["net_path"])
    net, offset = import_xodr(xodr)
    back = LaneMap.from_net(net)
    a, b = ~src.is_internal, ~back.is_internal
    assert a.sum() == b.sum()
    assert sorted(np.bincount(src.edge_of[a]).tolist()) == sorted(np.bincount(back.edge_of[b]).tolist())
    assert np.sort(back.length[b]) == pytest.approx(np.sort(src.length[a]), rel=0.01)
    # the frame: a source lane's centre is a lane centre of the import once shifted by its netOffset
    mid = src.to_xy(np.array([int(np.flatnonzero(a)[0])]), np.array([50.0]), np.zeros(1))[0]
    moved = mid + np.asarray(offset)
    lane = back.match(moved, None)
    assert lane[0] >= 0 and abs(back.frenet(moved, lane)[1][0]) < 0.05


@pytest.mark.slow
def test_round_trip_reproduces_the_adversary_and_the_ego(exported, adv_run, tmp_path):
    out = run(RunSetup(ScriptWorld.of(exported / "scenario.xosc"), "idm", progress=False), tmp_path)
    orig = RunLog.load(adv_run / "runlog.npz")
    new = out.log
    assert new.num_steps == orig.num_steps
    adv = str(orig.agent_ids[orig.role == ROLE_ADVERSARY][0])
    assert list(new.agent_ids[new.role == ROLE_ADVERSARY]) == [adv]
    ox, oy = out.result["config"]["net_offset"]  # the re-imported net's frame (docs/scenarios.md)
    for vid, tol in ((adv, 0.2), ("ego", 0.5)):
        i, j = list(orig.agent_ids).index(vid), list(new.agent_ids).index(vid)
        err = np.hypot(orig.x[:, i] - (new.x[:, j] - ox), orig.y[:, i] - (new.y[:, j] - oy))
        assert np.nanmax(err) < tol, vid
    assert out.result["config"]["ego_entity"] == "ego"


@pytest.mark.slow
def test_stress_export_writes_the_adv_runs_of_the_store(batch, exported):
    (run,) = stored_adv_runs(batch, "all")
    xosc = batch / "scenarios" / run.job / "scenario.xosc"
    assert (xosc.parent / "road.xodr").is_file()
    assert schema_errors(xosc, OSC_XSD, engine="lxml") == []
    near = {o.get("name") for o in ET.parse(xosc).getroot().iter("ScenarioObject")}  # --background near
    every = {o.get("name") for o in ET.parse(exported / "scenario.xosc").getroot().iter("ScenarioObject")}
    assert {"ego"} < near < every
    assert [r.job for r in stored_adv_runs(batch)] == ([run.job] if run.ego_at_fault else [])  # the default


def _cut_in_xosc(tmp, xodr_name: str, unsupported: bool = False) -> str:
    """A cut-in written with scenariogeneration: a car in the left lane brakes to 15 m/s and changes into
    the ego's lane (OpenDRIVE lane -2 of the 3-lane road) while the ego approaches at 25 m/s."""
    from scenariogeneration import xosc

    def car(name):
        return xosc.Vehicle(name, xosc.VehicleCategory.car, xosc.BoundingBox(1.9, 4.6, 1.5, 0.0, 0.0, 0.75),
                            xosc.Axle(0.5, 0.7, 1.6, 2.9, 0.35), xosc.Axle(0.5, 0.7, 1.6, 0.0, 0.35), 60, 5, 8)

    entities = xosc.Entities()
    entities.add_scenario_object("Ego", car("Ego"))
    entities.add_scenario_object("cutter", car("cutter"))
    step = xosc.TransitionDynamics(xosc.DynamicsShapes.step, xosc.DynamicsDimension.time, 0)
    init = xosc.Init()
    init.add_init_action("Ego", xosc.TeleportAction(xosc.WorldPosition(300.0, -5.25, 0, 0)))
    init.add_init_action("Ego", xosc.AbsoluteSpeedAction(25.0, step))
    init.add_init_action("cutter", xosc.TeleportAction(xosc.WorldPosition(345.0, -1.75, 0, 0)))
    init.add_init_action("cutter", xosc.AbsoluteSpeedAction(22.0, step))

    def at(t):
        return xosc.ValueTrigger(f"at{t}", 0, xosc.ConditionEdge.none,
                                 xosc.SimulationTimeCondition(t, xosc.Rule.greaterThan))

    brake = xosc.Event("brake", xosc.Priority.parallel)
    if unsupported:
        brake.add_action("brake", xosc.RelativeSpeedAction(-5.0, "Ego", step))
    else:
        brake.add_action("brake", xosc.AbsoluteSpeedAction(
            15.0, xosc.TransitionDynamics(xosc.DynamicsShapes.linear, xosc.DynamicsDimension.time, 3.0)))
    brake.add_trigger(at(0.5))
    change = xosc.Event("cut_in", xosc.Priority.parallel)
    change.add_action("cut_in", xosc.AbsoluteLaneChangeAction(
        -2, xosc.TransitionDynamics(xosc.DynamicsShapes.sinusoidal, xosc.DynamicsDimension.time, 2.5)))
    change.add_trigger(at(1.0))
    man = xosc.Maneuver("cut_in")
    man.add_event(brake)
    man.add_event(change)
    group = xosc.ManeuverGroup("cutter")
    group.add_actor("cutter")
    group.add_maneuver(man)
    act = xosc.Act("act", at(0.0))
    act.add_maneuver_group(group)
    story = xosc.Story("story")
    story.add_act(act)
    board = xosc.StoryBoard(init, xosc.ValueTrigger("stop", 0, xosc.ConditionEdge.none,
                                                    xosc.SimulationTimeCondition(6.0, xosc.Rule.greaterThan),
                                                    "stop"))
    board.add_story(story)
    path = tmp / ("bad.xosc" if unsupported else "cut_in.xosc")
    xosc.Scenario("cut-in", "test", xosc.ParameterDeclarations(), entities, board, xosc.RoadNetwork(xodr_name),
                  xosc.Catalog(), osc_minor_version=2).write_xml(str(path))
    return str(path)


@pytest.mark.slow
def test_a_hand_written_cut_in_changes_lane_and_reaches_its_speed(tmp_path):
    write_xodr(resolve_network("highway-3lane"), tmp_path / "highway.xodr")
    path = _cut_in_xosc(tmp_path, "highway.xodr")
    assert schema_errors(path, OSC_XSD, engine="lxml") == []
    assert main(["run", "--scenario", path, "--planner", "idm", "-o", str(tmp_path / "runs"), "--quiet"]) == 0
    (run,) = (tmp_path / "runs").iterdir()
    log, result = RunLog.load(run / "runlog.npz"), json.loads((run / "result.json").read_text())
    assert result["config"]["ego_entity"] == "Ego" and (run / "replay.sumocfg").is_file()
    assert log.num_steps == 60
    c, e = list(log.agent_ids).index("cutter"), log.ego_index
    lm = LaneMap.from_net(result["config"]["net_path"])
    ego_lane = lm.match(np.array([[log.x[0, e], log.y[0, e]]]), np.array([log.heading[0, e]]))
    start = lm.match(np.array([[log.x[0, c], log.y[0, c]]]), np.array([0.0]))
    assert lm.left[ego_lane[0]] == start[0]  # it starts in the lane left of the ego's
    _, d = lm.frenet(np.stack([log.x[:, c], log.y[:, c]], 1), np.repeat(ego_lane, log.num_steps))
    assert abs(d[0]) > 3.0 and abs(d[-1]) < 0.05  # and ends on the ego lane's centreline
    t = log.t
    assert abs(d[t <= 0.95]).min() > 3.0  # not before its trigger
    assert log.speed[0, c] == pytest.approx(22.0, abs=1e-6)
    assert log.speed[t >= 3.6, c] == pytest.approx(15.0, abs=0.05)  # linear over 3 s from t = 0.5
    assert log.speed[(t > 1.0) & (t < 3.4), c].min() > 15.2  # a ramp, not a step
    assert np.isfinite(log.x[:, e]).all() and log.x[-1, e] > log.x[0, e] + 50.0  # the planner drove the ego


@pytest.mark.slow
def test_unsupported_actions_and_bad_files_are_one_line_exit_2(tmp_path, capsys):
    write_xodr(resolve_network("highway-3lane"), tmp_path / "highway.xodr")
    bad = _cut_in_xosc(tmp_path, "highway.xodr", unsupported=True)
    assert main(["run", "--scenario", bad, "-o", str(tmp_path / "runs")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "does not support: SpeedAction RelativeTargetSpeed" in err
    garbled = tmp_path / "garbled.xosc"
    garbled.write_text(open(bad).read()[:-400])
    assert main(["run", "--scenario", str(garbled)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(garbled) in err
    assert main(["run", "--scenario", str(tmp_path / "missing.xosc")]) == 2
    assert "not found" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


def test_a_run_exported_without_its_background_is_the_ego_alone(tmp_path):
    """A nominal run (no adversary) with --background none leaves only the ego: still a valid file, and it replays."""
    assert main(["run", "--duration", "1", "--quiet", "-o", str(tmp_path / "runs")]) == 0
    (run,) = (tmp_path / "runs").iterdir()
    assert main(["export", str(run), "-o", str(tmp_path / "x"), "--background", "none"]) == 0
    xosc = tmp_path / "x" / "scenario.xosc"
    assert schema_errors(xosc, OSC_XSD, engine="lxml") == []
    assert main(["run", "--scenario", str(xosc), "-o", str(tmp_path / "again"), "--quiet"]) == 0
