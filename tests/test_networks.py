"""Network generators, presets, cache and input validation, against real netconvert/netgenerate."""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

import networks
from networks import PRESETS, HighwayParams, LaneMap, UserError, main_route, resolve_network
from networks.cache import entry_dir
from networks.highway import build_highway, reference_curve
from networks.sumo_tools import SumoToolError, find_tool, run_tool
from networks.urban import UrbanGridParams


@pytest.fixture(scope="session")
def nets(private_cache) -> dict[str, Path]:
    return {name: resolve_network(name) for name in PRESETS}


@pytest.fixture(scope="session")
def maps(nets) -> dict[str, LaneMap]:
    return {name: LaneMap.from_net(path) for name, path in nets.items()}


def _edge_lanes(lm: LaneMap, edge: str) -> int:
    return len(lm.lanes_of(edge))


def _junction_types(path: Path) -> dict[str, str]:
    root = ET.parse(path).getroot()
    return {j.get("id"): j.get("type") for j in root.iter("junction") if j.get("type") != "internal"}


EXPECTED_MAIN_LANES = {
    "highway-3lane": [3, 3, 3],
    "highway-2lane": [2, 2, 2],
    "highway-curved": [3, 3, 3],
    "highway-onramp": [3, 4, 3, 3],
    "highway-offramp": [3, 3, 4, 3],
    "highway-lanedrop": [3, 3, 2, 2],
}


@pytest.mark.parametrize("name", list(EXPECTED_MAIN_LANES))
def test_highway_presets_lane_counts_and_main_route(name, nets, maps):
    edges = main_route(LaneMap.from_net(nets[name]))
    assert edges == [f"main.{i}" for i in range(len(edges))]
    assert [_edge_lanes(maps[name], e) for e in edges] == EXPECTED_MAIN_LANES[name]
    assert edges == networks.main_edge_ids(PRESETS[name])
    total = sum(maps[name].length[maps[name].lanes_of(e)[-1]] for e in edges)
    assert total > 2400.0  # a 30 s run at 30 m/s stays on the road


def test_default_network_is_a_preset():
    assert networks.presets.DEFAULT_NETWORK == "highway-3lane" in PRESETS


def test_urban_grid_has_signalised_and_priority_junctions(nets, maps):
    types = _junction_types(nets["urban-grid"])
    assert "traffic_light" in types.values() and "priority" in types.values()
    lm = maps["urban-grid"]
    normal_edges = {lm.edge_ids[e] for e in lm.edge_of[~lm.is_internal]}
    assert all(_edge_lanes(lm, e) == 2 for e in normal_edges)
    assert lm.is_internal.any()


def test_cache_hit_does_not_rebuild(nets):
    path = nets["highway-3lane"]
    before = path.stat().st_mtime_ns
    again = resolve_network("highway-3lane")
    assert again == path and again.stat().st_mtime_ns == before
    assert [p.name for p in path.parent.parent.iterdir() if p.name.startswith(".")] == []  # no temp dirs left


def test_cache_key_depends_on_params_and_env(tmp_path, monkeypatch):
    a, b = HighwayParams(lanes=2, length=400.0), HighwayParams(lanes=2, length=500.0)
    monkeypatch.setenv("SUMO_BRIDGE_CACHE", str(tmp_path))
    assert entry_dir("highway", a.key(), 1) != entry_dir("highway", b.key(), 1)
    assert entry_dir("highway", a.key(), 1).is_relative_to(tmp_path)
    path = build_highway(a)
    assert path.is_relative_to(tmp_path) and (path.parent / "params.json").is_file()


def test_source_coordinates_kept(nets, maps):
    root = ET.parse(nets["highway-curved"]).getroot()
    assert root.find("location").get("netOffset") == "0.00,0.00"
    j = {e.get("id"): e for e in root.iter("junction")}
    p = PRESETS["highway-curved"]
    end, _ = reference_curve(p, np.array([p.length]))
    assert float(j["m0"].get("x")) == pytest.approx(0.0, abs=0.01)
    assert float(j["m0"].get("y")) == pytest.approx(0.0, abs=0.01)
    last = j[f"m{len(main_route(LaneMap.from_net(nets['highway-curved'])))}"]
    assert (float(last.get("x")), float(last.get("y"))) == pytest.approx(tuple(end[0]), abs=0.01)
    # the leftmost lane's centreline sits half a lane right of the median, starting at x = 0
    lm = maps["highway-3lane"]
    left = lm.lanes_of("main.0")[-1]
    assert lm.centerline(left)[0] == pytest.approx([0.0, -1.75], abs=0.01)


def test_on_ramp_acceleration_lane_ends_and_merges(maps):
    lm = maps["highway-onramp"]
    p = PRESETS["highway-onramp"]
    ramp = lm.lanes_of("onramp")[0]
    path = lm.route_path(ramp, 1e9)
    acc = path[-1]  # the ramp's lane leads onto lane 0 of the acceleration section, which ends there
    assert lm.edge_ids[lm.edge_of[acc]] == "main.1" and lm.lane_index[acc] == 0
    assert lm.successors[acc].size == 0 and lm.left[acc] >= 0  # must merge left
    assert lm.length[acc] == pytest.approx(p.accel_length, abs=10.0)  # less what the junctions take
    assert all(lm.is_internal[i] for i in path[1:-1])
    assert lm.speed_limit[ramp] < lm.speed_limit[acc]
    # the through lanes continue: main.1 lanes 1..3 -> main.2 lanes 0..2
    for k in (1, 2, 3):
        nxt = lm.route_path(lm.lanes_of("main.1")[k], 1e9)
        assert "main.3" in {lm.edge_ids[lm.edge_of[i]] for i in nxt}


def test_off_ramp_diverges(maps):
    lm = maps["highway-offramp"]
    dec = lm.lanes_of("main.2")[0]
    reached = {lm.edge_ids[lm.edge_of[i]] for i in lm.route_path(dec, 1e9)}
    assert "offramp" in reached and "main.3" not in reached
    assert lm.lanes_of("offramp").size == 1


def test_lane_drop_rightmost_lane_ends(maps):
    lm = maps["highway-lanedrop"]
    dropped = lm.lanes_of("main.1")[0]
    assert lm.successors[dropped].size == 0
    assert _edge_lanes(lm, "main.2") == 2


@pytest.mark.parametrize(
    "kwargs, fragment",
    [
        ({"lanes": 6}, "lanes"),
        ({"lanes": 1}, "lanes"),
        ({"curvature": "zigzag"}, "straight, constant, s-curve"),
        ({"curvature": "constant", "radius": 50.0}, "radius"),
        ({"length": -5.0}, "length"),
        ({"lane_width": "wide"}, "lane_width"),
        ({"on_ramp": True, "on_ramp_at": 100.0}, "on_ramp_at"),
        ({"on_ramp": True, "off_ramp": True, "on_ramp_at": 1000.0, "off_ramp_at": 1300.0}, "overlap"),
    ],
)
def test_bad_highway_params(kwargs, fragment):
    with pytest.raises(UserError, match=fragment):
        HighwayParams(**kwargs)


def test_bad_urban_params():
    with pytest.raises(UserError, match="columns"):
        UrbanGridParams(columns=1)


def test_unknown_preset_lists_choices():
    with pytest.raises(UserError) as err:
        resolve_network("highway-9lane")
    assert "highway-3lane" in str(err.value) and "urban-grid" in str(err.value)
    assert "\n" not in str(err.value)


def test_missing_and_malformed_net_files(tmp_path):
    with pytest.raises(UserError, match="not found"):
        resolve_network(str(tmp_path / "nope.net.xml"))
    garbage = tmp_path / "garbage.net.xml"
    garbage.write_text("this is not xml")
    with pytest.raises(UserError, match="not readable XML"):
        resolve_network(str(garbage))
    wrong = tmp_path / "wrong.net.xml"
    wrong.write_text("<routes></routes>")
    with pytest.raises(UserError, match="expected a SUMO <net>"):
        resolve_network(str(wrong))
    truncated = tmp_path / "truncated.net.xml"
    truncated.write_text('<net version="1.20"><edge id="a">')
    with pytest.raises(UserError, match="truncated"):
        resolve_network(str(truncated))
    with pytest.raises(UserError, match="not found"):
        LaneMap.from_net(tmp_path / "nope.net.xml")


def test_existing_net_file_resolves(nets, tmp_path):
    copy = tmp_path / "mine.net.xml"
    copy.write_bytes(nets["highway-2lane"].read_bytes())
    assert resolve_network(str(copy)) == copy
    assert LaneMap.from_net(copy).n_lanes == LaneMap.from_net(nets["highway-2lane"]).n_lanes


def test_tool_failure_reports_stderr(tmp_path):
    assert os.path.isfile(find_tool("netconvert"))
    with pytest.raises(SumoToolError, match="netconvert failed") as err:
        run_tool("netconvert", ["--node-files", "missing.nod.xml", "-o", "x.net.xml"], cwd=tmp_path)
    assert "missing.nod.xml" in str(err.value)


def _simulate(net: Path, routes: str, tmp_path: Path, end: int = 250) -> tuple[ET.Element, str]:
    rou = tmp_path / "r.rou.xml"
    rou.write_text(routes)
    out = run_tool(
        "sumo",
        ["-n", str(net), "-r", str(rou), "--end", str(end), "--no-step-log", "--duration-log.statistics",
         "--tripinfo-output", str(tmp_path / "ti.xml"), "--xml-validation", "never"],
    )
    return ET.parse(tmp_path / "ti.xml").getroot(), out


def test_sumo_drives_ramps_and_lane_drop(nets, tmp_path):
    """SUMO's own vehicles merge off the acceleration lane, take the exit and squeeze past the lane drop."""
    flows = (
        '<flow id="{id}" route="{route}" begin="0" end="60" vehsPerHour="{vph}" departSpeed="max" departLane="{lane}"/>'
    )
    cases = {
        "highway-onramp": {"ramp": "onramp main.1 main.2 main.3", "main": "main.0 main.1 main.2 main.3"},
        "highway-offramp": {"ramp": "main.0 main.1 main.2 offramp", "main": "main.0 main.1 main.2 main.3"},
        "highway-lanedrop": {"ramp": "main.0 main.1 main.2 main.3", "main": "main.0 main.1 main.2 main.3"},
    }
    for name, routes in cases.items():
        xml = "<routes>\n" + "".join(f'<route id="{r}" edges="{e}"/>\n' for r, e in routes.items())
        xml += flows.format(id="a", route="ramp", vph=900, lane="best") + "\n"
        xml += flows.format(id="b", route="main", vph=1800, lane="random") + "\n</routes>\n"
        trips, log = _simulate(nets[name], xml, tmp_path)
        ramp_trips = [t for t in trips.iter("tripinfo") if t.get("id").startswith("a")]
        assert len(ramp_trips) >= 10, name
        assert "Teleports" not in log, name


def _build_small(_i: int) -> str:
    return str(build_highway(HighwayParams(lanes=2, length=450.0, curvature="constant", radius=300.0)))


def test_two_processes_racing_on_one_entry(tmp_path, monkeypatch):
    from concurrent.futures import ProcessPoolExecutor

    monkeypatch.setenv("SUMO_BRIDGE_CACHE", str(tmp_path))
    with ProcessPoolExecutor(2) as pool:
        paths = list(pool.map(_build_small, range(4)))
    assert len(set(paths)) == 1 and LaneMap.from_net(paths[0]).n_lanes > 0
    leftovers = [p for p in (tmp_path / "networks").iterdir() if p.name.startswith(".")]
    assert leftovers == []
