"""The stress bench on networks that are not its scenes' own: automatic ego placement (the route, an on-ramp
merge), named routes in scene files, your own demand (route files, .sumocfg), left-hand traffic, bad input.

Every network is written here and converted by the real netconvert; stress runs use real SUMO and the shipped
adversary (2 s scenes: the placement, the selection and the plumbing are under test, not the scores).
"""
from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import pytest

from networks.lanemap import LaneMap
from networks.lanewalk import walk
from networks.presets import resolve_network
from networks.routes import choose_route, merges
from networks.sumo_tools import run_tool
from scenarios.batch import parse_grid
from scenarios.scene_config import SceneConfig
from scenarios.scene import merge_anchor, prepare_scene
from scenarios.stress.spec import library_names, load_scenario
from scenarios.stress.runner import run_scene
from scenarios.stress.table import load_records
from sumo_bridge.runlog import RunLog
from sumo_bridge_cli.main import main
from .cli_helpers import one_line_error
from .osm_helpers import write_osm

pytestmark = pytest.mark.slow

HIGHWAY_KINDS = [n for n in library_names() if n.startswith(("cut-in-", "lead-brake-", "combined-"))]


def netconvert(d: Path, nodes: str, edges: str, *extra: str, name: str = "n.net.xml") -> Path:
    (d / "n.nod.xml").write_text(f"<nodes>{nodes}</nodes>")
    (d / "n.edg.xml").write_text(f"<edges>{edges}</edges>")
    run_tool("netconvert", ["-n", "n.nod.xml", "-e", "n.edg.xml", "--no-warnings", "--no-turnarounds", *extra,
                            "-o", name], cwd=d)
    return d / name


def motorway(d: Path, lefthand: bool) -> Path:
    """A 2.5 km 3-lane motorway, an on-ramp joining at 1 km from the kerb side (ramps guessed: an acceleration
    lane), driving side as asked."""
    side = 1 if lefthand else -1  # the kerb: left of the direction of travel on a lefthand net
    nodes = (f'<node id="A" x="0" y="0"/><node id="B" x="1000" y="0"/><node id="D" x="2500" y="0"/>'
             f'<node id="R" x="300" y="{side * 120}"/>')
    edges = ('<edge id="a" from="A" to="B" numLanes="3" speed="33" type="highway.motorway"/>'
             '<edge id="c" from="B" to="D" numLanes="3" speed="33" type="highway.motorway"/>'
             '<edge id="ramp" from="R" to="B" numLanes="1" speed="22" type="highway.motorway_link"/>')
    return netconvert(d, nodes, edges, "--ramps.guess", *(["--lefthand"] if lefthand else []),
                      name=f"motorway-{'lht' if lefthand else 'rht'}.net.xml")


@pytest.fixture(scope="module")
def nets(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("real-roads-stress")
    grid = d / "grid.net.xml"
    run_tool("netgenerate", ["--grid", "--grid.number", "4", "--grid.length", "200", "--default.lanenumber", "2",
                             "--no-warnings", "-o", str(grid)])
    return {"osm": write_osm(d / "motorway.osm"), "grid": grid, "lht": motorway(d, True), "rht": motorway(d, False)}


def test_merge_scenes_start_before_the_networks_merge_or_say_why_not(nets):
    anchor = merge_anchor(load_scenario("cut-in-onramp").scene)
    assert anchor == pytest.approx(100.0, abs=3.0)  # highway-onramp: ego at 700 m, the acceleration lane at 800 m
    assert merge_anchor(load_scenario("cut-in-straight").scene) is None
    for name in ("osm", "lht", "rht"):
        scene = prepare_scene(SceneConfig(network=str(nets[name]), ego_before_merge=anchor, ego_lane=0))
        at = merges(scene.lanemap, scene.route_edges)
        assert at and scene.unfit is None and not scene.warnings, (name, scene.warnings)
        start = sum(float(scene.lanemap.length[scene.lanemap.lanes_of(e)].max())
                    for e in scene.route_edges[: scene.route_edges.index(scene.ego_edge)]) + scene.ego_pos
        assert start == pytest.approx(at[0] - anchor, abs=0.5) and "before the on-ramp merge" in scene.route_reason
    grid = prepare_scene(SceneConfig(network=str(nets["grid"]), ego_before_merge=anchor))
    assert not merges(grid.lanemap, grid.route_edges) and "has no on-ramp" in grid.unfit  # junctions are not merges
    # a grid moves merge scenes to the other network's merge, and leaves every other scene's params (and hash) alone
    g = parse_grid({"grid": {"scenarios": HIGHWAY_KINDS, "planners": ["idm"], "networks": [str(nets["osm"])]}},
                   nets["osm"].parent / "g.toml")
    placed = {r.scenario: r.params.get("ego_before_merge") for r in g.runs}
    assert {n for n, v in placed.items() if v is not None} == {n for n in HIGHWAY_KINDS if n.endswith("-onramp")}
    own = parse_grid({"grid": {"scenarios": ["cut-in-onramp"], "networks": ["highway-onramp"]}}, Path("g.toml"))
    assert "ego_before_merge" not in own.runs[0].params


def test_stress_on_networks_that_are_not_the_scenes(nets, tmp_path, capsys):
    """One scene of each highway rule on the OSM motorway and on a left-hand motorway: placed, an adversary
    found, no traceback; an on-ramp scene on a grid is skipped, saying why."""
    out = tmp_path / "stress"
    assert main(["stress", "--network", f"{nets['osm']},{nets['lht']}", "--planner", "idm", "--scenarios",
                 "cut-in-onramp,lead-brake-straight,combined-curved", "--duration", "1", "--workers", "1",
                 "-o", str(out), "--quiet"]) == 0
    assert "Traceback" not in capsys.readouterr().out
    records = {(r["scenario"], r["factors"]["network"]): r for r in load_records(out)}
    assert len(records) == 6
    for rec in records.values():  # every rule found its adversary on both motorways
        assert "skipped" not in rec and "error" not in rec and rec["no_adv"]["score"] > 90.0, rec
    for path in out.glob("runs/*/no-adv/result.json"):
        config = json.loads(path.read_text())["config"]
        assert "motorway" in config["route_reason"]
        if config["scenario"].get("ego_before_merge") is not None:  # the on-ramp scene
            assert "before the on-ramp merge" in config["route_reason"] and config["ego"]["lane"] == 0  # the kerb
    onramp = load_scenario("cut-in-onramp")
    grid = dataclasses.replace(onramp, scene=dataclasses.replace(onramp.scene, network=str(nets["grid"]),
                                                                  ego_before_merge=100.0))
    record = run_scene(grid, "idm", tmp_path / "grid")  # no SUMO runs: the rollout says why there is none
    assert record["skipped"].startswith("network grid.net.xml has no on-ramp merging into the ego's route")


def test_left_hand_lane_ends_hand_over_to_the_overtaking_side(tmp_path):
    """A middle lane that ends moves to the lane away from the kerb on either driving side (left, or right on a
    lefthand net): the side SUMO overtakes on."""
    nodes = '<node id="A" x="0" y="0"/><node id="B" x="300" y="0"/><node id="C" x="600" y="0"/>'
    edges = ('<edge id="a" from="A" to="B" numLanes="3" speed="30"/>'
             '<edge id="b" from="B" to="C" numLanes="3" speed="30"/>')
    (tmp_path / "n.con.xml").write_text('<connections><connection from="a" to="b" fromLane="0" toLane="0"/>'
                                        '<connection from="a" to="b" fromLane="2" toLane="2"/></connections>')
    for lefthand in (False, True):
        net = netconvert(tmp_path, nodes, edges, "-x", "n.con.xml", *(["--lefthand"] if lefthand else []))
        lm = LaneMap.from_net(net)
        assert lm.lefthand == lefthand
        path = walk(lm, lm.index["a_1"], 400.0, change_lanes=True)
        assert lm.lane_ids[path[1]] == "a_2", (lefthand, [lm.lane_ids[i] for i in path])
        assert lm.lane_ids[path[1]] == lm.lane_ids[(lm.right if lefthand else lm.left)[lm.index["a_1"]]]


ROUTE_SCENE = '''
name = "{name}"
[scene]
network = "{network}"
duration = 2.0
ego_start = 100.0
{route}
[adversary]
rule = "lead_brake"
[guidance]
sampler = "dps"
[[guidance.energy]]
type = "braking"
'''


def test_scene_files_name_routes_and_route_files(tmp_path, capsys):
    edges = choose_route(LaneMap.from_net(resolve_network("highway-3lane"))).edges  # main.0, main.1, main.2
    good = tmp_path / "named.toml"
    good.write_text(ROUTE_SCENE.format(name="named", network="highway-3lane", route=f"route = {edges[1:]!r}"))
    scn = load_scenario(good)
    assert scn.scene.route == edges[1:] and scn.scene.key() != load_scenario_without_route(tmp_path).scene.key()
    scene = prepare_scene(scn.scene)
    assert scene.route_edges == edges[1:] and scene.ego_edge == edges[1] and "the scene's route" in scene.route_reason
    moved = prepare_scene(SceneConfig(network="urban-grid", route=edges[1:]))  # another network: chosen
    assert moved.route_edges != edges[1:] and "does not fit this network" in moved.warnings[0]
    for route, words in ((f"route = {edges[::-1]!r}", ("no passenger connection", edges[2])),
                         ('route = ["main.0", "nowhere"]', ("'nowhere'", "does not exist")),
                         ("route = []", ("list of edge ids",))):
        bad = tmp_path / "bad.toml"
        bad.write_text(ROUTE_SCENE.format(name="bad", network="highway-3lane", route=route))
        one_line_error(capsys, ["stress", "--scenarios", str(bad), "-o", str(tmp_path / "o")], "bad.toml", *words)
    # a scene file's own route file, relative to it
    (tmp_path / "bg.rou.xml").write_text("<routes></routes>\n")
    withfile = tmp_path / "withfile.toml"
    withfile.write_text(ROUTE_SCENE.format(name="withfile", network="highway-3lane", route='routes = "bg.rou.xml"'))
    assert load_scenario(withfile).scene.routes == str(tmp_path / "bg.rou.xml")


def load_scenario_without_route(tmp_path: Path):
    path = tmp_path / "plain.toml"
    path.write_text(ROUTE_SCENE.format(name="plain", network="highway-3lane", route=""))
    return load_scenario(path)


def sumocfg(d: Path, net: Path, routes: list[str]) -> Path:
    shutil.copy(net, d / "net.net.xml")
    files = f'<route-files value="{",".join(routes)}"/>' if routes else ""
    (d / "run.sumocfg").write_text(f'<configuration><input><net-file value="net.net.xml"/>{files}</input>'
                                   '</configuration>\n')
    return d / "run.sumocfg"


def own_demand(d: Path, edges: list[str], name: str = "mine.rou.xml") -> Path:
    """Your own vehicles on the road at t = 0 (one 75 m ahead of the lead-brake ego in lane 1), and a flow."""
    ego = load_scenario("lead-brake-straight").scene.ego_start
    cars = [(x, lane) for x in (50, 150, 250, ego - 150, ego + 75, ego + 150) for lane in range(3)]
    lines = [f'  <route id="r" edges="{" ".join(edges)}"/>']
    lines += [f'  <vehicle id="mine.{k}" route="r" depart="0" departPos="{x}" departLane="{lane}" departSpeed="25"/>'
              for k, (x, lane) in enumerate(sorted(cars))]
    lines.append('  <flow id="mineflow" route="r" begin="1" end="60" vehsPerHour="1800" departLane="random"/>')
    (d / name).write_text("<routes>\n" + "\n".join(lines) + "\n</routes>\n")
    return d / name


def test_your_own_demand_in_stress_and_a_sumocfg(tmp_path, capsys):
    """`stress --network RUN.sumocfg`: its net and its route files; the adversary is one of your vehicles."""
    net = resolve_network("highway-3lane")
    edges = choose_route(LaneMap.from_net(net)).edges
    own_demand(tmp_path, edges)
    cfg = sumocfg(tmp_path, net, ["mine.rou.xml"])
    out = tmp_path / "stress"
    assert main(["stress", "--network", str(cfg), "--planner", "idm", "--scenarios", "lead-brake-straight",
                 "--duration", "1", "--workers", "1", "-o", str(out), "--quiet"]) == 0
    (rec_path,) = out.glob("runs/*/record.json")
    rec = json.loads(rec_path.read_text())
    assert rec["selection"]["vehicle"].startswith("mine"), rec["selection"]
    ids = [str(i) for i in RunLog.load(rec_path.parent / "adv" / "runlog.npz").agent_ids]
    assert not any(i.startswith(("bg", "in")) for i in ids), ids  # nothing generated beside the ego
    # the grid's identity holds the route files' content, not their place
    grid = {"scenarios": ["lead-brake-straight"], "networks": [str(cfg)], "routes": [str(cfg)]}
    a = parse_grid({"grid": grid}, tmp_path / "g.toml").runs[0]
    moved = tmp_path / "moved"
    moved.mkdir()
    own_demand(moved, edges)
    b = parse_grid({"grid": {**grid, "routes": [str(moved / "mine.rou.xml")]}}, tmp_path / "g.toml").runs[0]
    assert a.params["routes"] != b.params["routes"] and a.identity_params() == b.identity_params()
    capsys.readouterr()
    # bad demand files: one line, exit 2
    (tmp_path / "empty").mkdir()
    bare = sumocfg(tmp_path / "empty", net, [])
    one_line_error(capsys, ["stress", "--routes", str(bare), "-o", str(out)], "run.sumocfg", "no route-files")
    (tmp_path / "gone").mkdir()
    gone = sumocfg(tmp_path / "gone", net, ["missing.rou.xml"])
    one_line_error(capsys, ["run", "--network", str(gone), "-o", str(out)], "missing.rou.xml", "does not exist")
    (tmp_path / "bad.rou.xml").write_text("<additional></additional>\n")
    one_line_error(capsys, ["stress", "--routes", str(tmp_path / "bad.rou.xml"), "-o", str(out)], "bad.rou.xml",
                   "<routes>")
    (tmp_path / "x.sumocfg").write_text("<net/>\n")
    one_line_error(capsys, ["run", "--network", str(tmp_path / "x.sumocfg"), "-o", str(out)], "x.sumocfg",
                   "<configuration>")


NO_CAR_XODR = """<?xml version="1.0" standalone="yes"?>
<OpenDRIVE><header revMajor="1" revMinor="4" name="" version="1"/>
<road name="path" length="200" id="1" junction="-1"><link/>
<planView><geometry s="0" x="0" y="0" hdg="0" length="200"><line/></geometry></planView>
<lanes><laneSection s="0"><center><lane id="0" type="none" level="false"/></center>
<right><lane id="-1" type="sidewalk" level="false"><width sOffset="0" a="2" b="0" c="0" d="0"/></lane>
<lane id="-2" type="biking" level="false"><width sOffset="0" a="1.5" b="0" c="0" d="0"/></lane></right>
</laneSection></lanes></road></OpenDRIVE>
"""


def test_opendrive_without_a_car_road_and_a_broken_one_are_one_line(tmp_path, capsys):
    (tmp_path / "paths.xodr").write_text(NO_CAR_XODR)
    one_line_error(capsys, ["run", "--network", str(tmp_path / "paths.xodr"), "-o", str(tmp_path)], "paths.xodr",
                   "no road a passenger car may drive")
    (tmp_path / "broken.xodr").write_text("<OpenDRIVE><road")
    one_line_error(capsys, ["stress", "--network", str(tmp_path / "broken.xodr"), "-o", str(tmp_path / "s")],
                   "broken.xodr", "netconvert")
