"""Real-road networks: lane permissions (cycleways, footpaths, rail), OSM and OpenDRIVE imports, bad inputs.

Every network here is written by the test and converted by the real netconvert; runs use real SUMO.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import shapely

from networks.errors import UserError
from networks.lanemap import LaneMap
from networks.presets import resolve_network
from networks.routes import check_route, choose_route, main_route, route_lanes
from networks.sumo_tools import run_tool
from scenarios.metrics.drivable_area import drivable_area_compliance
from scenarios.scene_config import SceneConfig
from scenarios.scene import prepare_scene
from sumo_bridge.observation import LaneSegments
from sumo_bridge_cli.main import main
from tests.test_metrics import make_log, track
from .cli_helpers import one_line_error
from .osm_helpers import write_osm

pytestmark = pytest.mark.slow

NODES = """<nodes>
 <node id="A" x="0" y="0"/> <node id="B" x="600" y="0"/> <node id="C" x="1200" y="0"/>
 <node id="S" x="800" y="-150"/> <node id="T" x="2800" y="-150"/>
 <node id="c0" x="0" y="30"/> <node id="c1" x="1200" y="30"/>
 <node id="f0" x="0" y="40"/> <node id="f1" x="1200" y="40"/>
 <node id="r0" x="0" y="60"/> <node id="r1" x="1200" y="60"/>
</nodes>"""
# a 3-lane motorway a -> b (b gains a bicycle lane at index 0); a side road whose only onward edge is a long
# cycleway (the longest path of the edge graph, so a route that ignored permissions would end there); a
# cycleway, a footpath and a rail line beside the road
EDGES = """<edges>
 <edge id="a" from="A" to="B" numLanes="3" speed="30" type="highway.motorway"/>
 <edge id="b" from="B" to="C" numLanes="4" speed="30" type="highway.motorway"><lane index="0" allow="bicycle"/></edge>
 <edge id="side" from="B" to="S" numLanes="1" speed="13"/>
 <edge id="cyc2" from="S" to="T" numLanes="1" speed="8" allow="bicycle"/>
 <edge id="cyc" from="c0" to="c1" numLanes="1" speed="8" allow="bicycle"/>
 <edge id="foot" from="f0" to="f1" numLanes="1" speed="2" allow="pedestrian"/>
 <edge id="rail" from="r0" to="r1" numLanes="1" speed="40" disallow="all"><lane index="0" allow="rail"/></edge>
</edges>"""
NOT_FOR_CARS = {"b_0", "cyc_0", "cyc2_0", "foot_0", "rail_0", ":S_0_0"}


@pytest.fixture(scope="module")
def mixed_net(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("mixed")
    (d / "t.nod.xml").write_text(NODES)
    (d / "t.edg.xml").write_text(EDGES)
    run_tool("netconvert", ["--node-files", "t.nod.xml", "--edge-files", "t.edg.xml", "--no-turnarounds",
                            "--offset.disable-normalization", "--no-warnings", "-o", "mixed.net.xml"], cwd=d)
    return d / "mixed.net.xml"


def test_lanemap_keeps_only_lanes_a_car_may_drive(mixed_net):
    lm = LaneMap.from_net(mixed_net)
    assert not NOT_FOR_CARS & set(lm.lane_ids)
    assert {"cyc", "cyc2", "foot", "rail"}.isdisjoint(lm.edge_ids)
    assert set(lm.other_lanes.lane_ids) == NOT_FOR_CARS
    assert lm.other_lanes.allowed("foot_0") == "pedestrian" and lm.other_lanes.allowed("rail_0") == "rail"
    b = lm.lanes_of("b")
    assert list(lm.lane_index[b]) == [1, 2, 3] and lm.right[b[0]] == -1  # the bicycle lane is nobody's neighbour
    assert lm.vclass == "passenger"
    bikes = LaneMap.from_net(mixed_net, vclass="bicycle")  # the class is configurable
    assert {"cyc_0", "cyc2_0", "b_0"} <= set(bikes.lane_ids) and "rail_0" not in bikes.lane_ids


def test_route_observation_and_drivable_area_never_use_them(mixed_net):
    lm = LaneMap.from_net(mixed_net)
    choice = choose_route(lm)
    assert choice.edges == ["a", "b"] == main_route(lm) and "motorway" in choice.reason
    assert NOT_FOR_CARS.isdisjoint(lm.lane_ids[i] for i in route_lanes(lm, choice.edges))
    with pytest.raises(UserError, match="not for passenger"):
        check_route(lm, ["a", "side", "cyc2"])
    seg = LaneSegments.from_lanemap(lm, 20.0, 20)
    assert set(seg.lane) <= set(range(lm.n_lanes)) and seg.points[..., 1].max() < 5.0  # nothing from y = 28..60
    area = lm.drivable_area
    for x, y in [(600, 28.4), (600, 38.4), (600, 58.4), (900, -11.2), (1500, -151.6)]:  # cycleway .. cycleway 2
        assert not shapely.contains_xy(area, x, y)
    T = 20
    on_road = make_log(track(T, x0=700.0, y0=-8.0, speed=10.0))
    on_bike_lane = make_log(track(T, x0=700.0, y0=-11.2, speed=10.0))
    on_cycleway = make_log(track(T, x0=100.0, y0=28.4, speed=5.0))
    assert drivable_area_compliance(on_road, lm).value == 1.0
    assert drivable_area_compliance(on_bike_lane, lm).value == 0.0
    assert drivable_area_compliance(on_cycleway, lm).value == 0.0


def test_scene_clamps_an_ego_lane_that_is_not_for_cars(mixed_net):
    scene = prepare_scene(SceneConfig(network=str(mixed_net), ego_start=800.0, ego_lane=0))
    assert scene.ego_edge == "b" and scene.ego_lane == 1
    assert any("not for passenger" in w for w in scene.warnings)


def test_run_on_the_mixed_network(mixed_net, tmp_path):
    assert main(["run", "--network", str(mixed_net), "--duration", "2", "--out", str(tmp_path)]) == 0
    result = json.loads(next(tmp_path.glob("*/result.json")).read_text())
    assert result["config"]["route_edges"] == ["a", "b"] and "motorway" in result["config"]["route_reason"]
    assert result["end_reason"] == "duration"


def test_osm_motorway_converts_keeps_its_projection_and_runs(tmp_path):
    net = resolve_network(str(write_osm(tmp_path / "motorway.osm")))
    assert resolve_network(str(tmp_path / "motorway.osm")) == net  # cached
    assert "+proj=utm" in net.read_text()[:4000]
    lm = LaneMap.from_net(net)
    assert any("motorway_link" in t for t in lm.edge_types)  # the ramp is there
    assert not any("cycleway" in t for t in lm.edge_types)  # the cycle path is not
    assert "motorway" in choose_route(lm).reason
    assert main(["run", "--network", str(tmp_path / "motorway.osm"), "--duration", "2", "--out",
                 str(tmp_path / "runs")]) == 0


def test_opendrive_round_trip_keeps_lanes_and_length(tmp_path):
    src = resolve_network("highway-2lane")
    run_tool("netconvert", ["-s", str(src), "--opendrive-output", str(tmp_path / "h.xodr"), "--no-warnings"])
    back = LaneMap.from_net(resolve_network(str(tmp_path / "h.xodr")))
    orig = LaneMap.from_net(src)
    n0, n1 = ~orig.is_internal, ~back.is_internal
    assert n0.sum() == n1.sum()
    assert back.length[n1].sum() == pytest.approx(orig.length[n0].sum(), rel=0.01)
    assert sum(edge_len(back, choose_route(back).edges)) == pytest.approx(
        sum(edge_len(orig, choose_route(orig).edges)), rel=0.01)


def edge_len(lm: LaneMap, edges: list[str]) -> list[float]:
    return [float(lm.length[lm.lanes_of(e)].max()) for e in edges]


def test_bad_inputs_are_one_line_exit_2(tmp_path, capsys):
    foot = write_osm(tmp_path / "foot.osm", motorway=False)
    one_line_error(capsys, ["run", "--network", str(foot), "--out", str(tmp_path)], "foot.osm", "no road")
    garbage = tmp_path / "garbage.osm"
    garbage.write_bytes(b"\x00\x01 not an osm file")
    one_line_error(capsys, ["run", "--network", str(garbage), "--out", str(tmp_path)], "garbage.osm", "netconvert")
    one_line_error(capsys, ["run", "--network", str(tmp_path / "missing.xodr"), "--out", str(tmp_path)],
                    "missing.xodr")
    # a hand-written net of footpaths only: LaneMap refuses it on one line
    d = tmp_path / "paths"
    d.mkdir()
    (d / "p.nod.xml").write_text('<nodes><node id="a" x="0" y="0"/><node id="b" x="500" y="0"/></nodes>')
    (d / "p.edg.xml").write_text('<edges><edge id="p" from="a" to="b" allow="pedestrian bicycle"/></edges>')
    run_tool("netconvert", ["-n", "p.nod.xml", "-e", "p.edg.xml", "--no-warnings", "-o", "p.net.xml"], cwd=d)
    one_line_error(capsys, ["run", "--network", str(d / "p.net.xml"), "--out", str(tmp_path)], "no road",
                    "passenger")


def test_left_hand_traffic_neighbours_are_geometric(tmp_path):
    (tmp_path / "l.nod.xml").write_text('<nodes><node id="a" x="0" y="0"/><node id="b" x="800" y="0"/></nodes>')
    (tmp_path / "l.edg.xml").write_text('<edges><edge id="e" from="a" to="b" numLanes="3" speed="30"/></edges>')
    run_tool("netconvert", ["-n", "l.nod.xml", "-e", "l.edg.xml", "--lefthand", "--no-warnings", "-o", "l.net.xml"],
             cwd=tmp_path)
    lm = LaneMap.from_net(tmp_path / "l.net.xml")
    assert lm.lefthand
    mid = lm.lanes_of("e")[1]
    for neighbour, sign in ((lm.left[mid], 1.0), (lm.right[mid], -1.0)):
        xy = lm.sample(int(neighbour), 400.0, 400.0, 1)
        _s, d = lm.frenet(xy, [mid])
        assert np.sign(d[0]) == sign
    assert main(["run", "--network", str(tmp_path / "l.net.xml"), "--duration", "1", "--out", str(tmp_path)]) == 0


def test_your_own_route_file_is_the_background(tmp_path, capsys):
    """`run --routes FILE`: the file's vehicles are the traffic, nothing is generated beside the ego."""
    from sumo_bridge.runlog import RunLog

    edges = prepare_scene(SceneConfig(network="highway-3lane")).route_edges
    routes = tmp_path / "mine.rou.xml"
    routes.write_text(f'<routes>\n  <flow id="mine" begin="0" end="60" vehsPerHour="3600" from="{edges[0]}" '
                      f'to="{edges[-1]}" departLane="random" departSpeed="max"/>\n</routes>\n')
    out = tmp_path / "runs"
    assert main(["run", "--network", "highway-3lane", "--routes", str(routes), "--duration", "4", "-o", str(out),
                 "--quiet"]) == 0
    (run_dir,) = out.iterdir()
    ids = [str(i) for i in RunLog.load(run_dir / "runlog.npz").agent_ids]
    assert any(i.startswith("mine") for i in ids) and not any(i.startswith(("bg", "in")) for i in ids), ids
    assert json.loads((run_dir / "result.json").read_text())["config"]["scenario"]["routes"] == str(routes)
    capsys.readouterr()
    (tmp_path / "bad.rou.xml").write_text("<additional></additional>\n")
    assert main(["run", "--routes", str(tmp_path / "bad.rou.xml"), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.rou.xml" in err[0] and "<routes>" in err[0]
