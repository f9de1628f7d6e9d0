"""A SUMO scenario as it is: a small city the test builds (a signalised 3x3 grid by netconvert, trips from a travel
demand that begins at 25200 s with a vTypeDistribution, a flow, a signal program and a detector in an additional
file), run through real SUMO: its clock, its signal program, an ego taken from its demand, bad configurations."""
from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from networks.sumo_tools import find_tool
from sumo_bridge.runlog import RunLog
from sumo_bridge_cli.main import main
from tests.cli_helpers import one_line_error

BEGIN = 25200
SPACING = 100.0


def _grid(d: Path) -> Path:
    """3x3 junctions (the centre `c` signalised), two-lane streets both ways, and an island road `iso` far off."""
    names = {(i, j): ("c" if (i, j) == (1, 1) else f"n{i}{j}") for i in range(3) for j in range(3)}
    nodes = [f'<node id="{n}" x="{i * SPACING}" y="{j * SPACING}" type="{"traffic_light" if n == "c" else "priority"}"/>'
             for (i, j), n in names.items()]
    nodes += ['<node id="x1" x="2000" y="0" type="priority"/>', '<node id="x2" x="2200" y="0" type="priority"/>']
    edges = ['<edge id="iso" from="x1" to="x2" numLanes="1" speed="13.89"/>']
    for (i, j), a in names.items():
        for di, dj in ((1, 0), (0, 1)):
            b = names.get((i + di, j + dj))
            if b is not None:
                edges += [f'<edge id="{a}.{b}" from="{a}" to="{b}" numLanes="2" speed="13.89"/>',
                          f'<edge id="{b}.{a}" from="{b}" to="{a}" numLanes="2" speed="13.89"/>']
    (d / "city.nod.xml").write_text("<nodes>\n" + "\n".join(nodes) + "\n</nodes>\n")
    (d / "city.edg.xml").write_text("<edges>\n" + "\n".join(edges) + "\n</edges>\n")
    net = d / "city.net.xml"
    subprocess.run([find_tool("netconvert"), "-n", str(d / "city.nod.xml"), "-e", str(d / "city.edg.xml"),
                    "-o", str(net), "--no-turnarounds", "true"], check=True, capture_output=True)
    return net


@pytest.fixture(scope="module")
def city(tmp_path_factory) -> dict:
    d = tmp_path_factory.mktemp("city")
    net = _grid(d)
    import sumolib

    graph = sumolib.net.readNet(str(net), withPrograms=True)
    edges = sorted(e.getID() for e in graph.getEdges() if e.getID() != "iso")
    (program,) = graph.getTLS("c").getPrograms().values()
    held = program.getPhases()[2].state  # the default program's second green
    rng = np.random.default_rng(0)
    entries = [(BEGIN, f'  <flow id="f" type="cars" begin="{BEGIN}" end="{BEGIN + 600}" vehsPerHour="300" '
                       'from="n20.n21" to="n01.n02"/>'),
               (BEGIN + 41, f'  <trip id="big" type="truck" depart="{BEGIN + 41}" from="n00.n01" to="n22.n21" '
                            'departSpeed="max"/>')]
    for k in range(150):
        a, b = rng.choice(edges, 2, replace=False)
        entries.append((BEGIN + 2 * k, f'  <trip id="t{k}" type="cars" depart="{BEGIN + 2 * k}" from="{a}" '
                                       f'to="{b}" departLane="best" departSpeed="max"/>'))
    entries.sort(key=lambda e: e[0])  # SUMO skips what a route file lists out of departure order
    (d / "demand.rou.xml").write_text(
        '<routes>\n  <vTypeDistribution id="cars">\n'
        '    <vType id="small" length="4.5" width="1.8" probability="0.7"/>\n'
        '    <vType id="van" length="6.0" width="2.0" probability="0.3"/>\n  </vTypeDistribution>\n'
        '  <vType id="truck" length="8.0" width="2.5"/>\n'
        + "\n".join(line for _, line in entries) + "\n</routes>\n")
    # the centre's own program replaced by one of the additional file (one green held: plain to see), and a detector
    # whose output directory does not exist (SUMO would refuse to start on it: detectors are left out)
    (d / "city.add.xml").write_text(
        '<additional>\n  <tlLogic id="c" type="static" programID="mine" offset="0">\n'
        f'    <phase duration="9999" state="{held}"/>\n  </tlLogic>\n'
        '  <e1Detector id="d0" lane="n00.n01_0" pos="20" period="60" file="no/such/dir/det.xml"/>\n'
        '</additional>\n')
    cfg = _config(d, "city.sumocfg")
    return {"dir": d, "cfg": cfg, "edges": edges, "held": held}


def _config(d: Path, name: str, begin: float = BEGIN, end: float = BEGIN + 3600, step: float = 0.1,
            routes: str = "demand.rou.xml") -> Path:
    (d / name).write_text(
        '<configuration>\n  <input>\n    <net-file value="city.net.xml"/>\n'
        f'    <route-files value="{routes}"/>\n    <additional-files value="city.add.xml"/>\n  </input>\n'
        f'  <time>\n    <begin value="{begin}"/>\n    <end value="{end}"/>\n    <step-length value="{step}"/>\n'
        '  </time>\n  <output>\n    <tripinfo-output value="no/such/dir/trips.xml"/>\n  </output>\n'
        '</configuration>\n')
    return d / name


def _run(out: Path, *argv: str) -> tuple[dict, RunLog]:
    assert main(["run", *argv, "--duration", "3", "-o", str(out), "--quiet"]) == 0
    (result,) = out.glob("*/result.json")
    return json.loads(result.read_text()), RunLog.load(result.parent / "runlog.npz")


def test_a_city_configuration_runs_at_its_own_time(city, tmp_path):
    """`run --network city.sumocfg`: SUMO's clock from 25200 s, the demand on the road from the ego's first step,
    the ego a vehicle of the demand named in result.json, the additional file's signal program in force."""
    result, log = _run(tmp_path / "a", "--network", str(city["cfg"]))
    cfg = result["config"]
    assert cfg["begin_s"] == BEGIN and 0 < cfg["warmup_s"] <= 300
    ego = cfg["ego"]
    assert ego["from_demand"] and ego["vehicle"] in {str(i) for i in log.agent_ids}
    assert log.agent_ids[log.ego_index] == ego["vehicle"] and ego["depart_s"] >= BEGIN + cfg["warmup_s"]
    assert "long and busy route" in cfg["route_reason"]
    assert ego["length"] in (4.5, 6.0)  # its vType's, drawn from the distribution
    assert np.isfinite(log.x[0]).sum() >= 10  # background traffic from the first step
    from networks.lanemap import LaneMap

    links = LaneMap.from_net(cfg["net_path"]).signals
    mine = [k for k, tls in enumerate(links.tls) if tls == "c"]
    held = links.codes({"c": city["held"]})[mine]
    assert mine and (log.extras["signal_state"][:, mine] == held).all()  # the additional file's program
    assert result["metrics"]["score"] > 0


def test_the_ego_named_from_the_demand_and_a_routed_ego(city, tmp_path):
    """--ego VEH_ID takes over that trip at its departure with its type's size; --ego-route FROM,TO routes a new
    ego; the expert is the same vehicle driven by SUMO over the same window."""
    result, log = _run(tmp_path / "b", "--network", str(city["cfg"]), "--ego", "big")
    ego = result["config"]["ego"]
    assert ego["vehicle"] == "big" and ego["depart_s"] == BEGIN + 41
    assert (ego["length"], ego["width"]) == (8.0, 2.5)
    i = log.ego_index
    assert (log.length[i], log.width[i]) == (8.0, 2.5)
    assert result["config"]["route_edges"][0] == "n00.n01" and result["config"]["route_edges"][-1] == "n22.n21"
    m = result["metrics"]
    assert m["expert_progress_m"] > 10 and m["ego_progress_m"] > 0.5 * m["expert_progress_m"]
    result, log = _run(tmp_path / "f", "--network", str(city["cfg"]), "--ego", "f.3")  # a flow's 4th vehicle
    assert result["config"]["ego"]["depart_s"] == BEGIN + 3 * 12.0 and log.agent_ids[log.ego_index] == "f.3"
    assert result["config"]["route_edges"][0] == "n20.n21" and result["config"]["route_edges"][-1] == "n01.n02"
    result, log = _run(tmp_path / "c", "--network", str(city["cfg"]), "--ego-route", "n00.n10,n21.n22",
                       "--warmup", "20")
    cfg = result["config"]
    assert cfg["ego"]["vehicle"] == "ego" and not cfg["ego"]["from_demand"] and cfg["ego"]["depart_s"] == BEGIN + 20
    assert cfg["route_edges"][0] == "n00.n10" and cfg["route_edges"][-1] == "n21.n22"
    assert np.isfinite(log.x[0]).sum() >= 5


def test_bad_configurations_are_one_line(city, tmp_path, capsys):
    d, out = city["dir"], str(tmp_path / "o")
    one_line_error(capsys, ["run", "--network", str(city["cfg"]), "--begin", "0", "-o", out],
                   "no vehicle departs between 0 s and", f"{BEGIN:g} s")
    one_line_error(capsys, ["run", "--network", str(_config(d, "late.sumocfg", begin=30000, end=20000)), "-o", out],
                   "late.sumocfg", "begin 30000 s is not before its end 20000 s")
    one_line_error(capsys, ["run", "--network", str(city["cfg"]), "--begin", "90000", "-o", out], "ends at")
    one_line_error(capsys, ["run", "--network", str(city["cfg"]), "--ego", "nobody", "-o", out],
                   "no vehicle 'nobody'")
    one_line_error(capsys, ["run", "--network", str(_config(d, "coarse.sumocfg", step=0.5)), "-o", out],
                   "step-length 0.5 s", "0.1 s")
    (d / "island.rou.xml").write_text(f'<routes><trip id="lost" depart="{BEGIN}" from="iso" to="n00.n01"/></routes>\n')
    one_line_error(capsys, ["run", "--network", str(_config(d, "island.sumocfg", routes="island.rou.xml")),
                            "-o", out], "lost", "iso", "no road")
    one_line_error(capsys, ["run", "--network", str(city["cfg"]), "--ego-route", "iso,n00.n01", "-o", out],
                   "no road", "iso")
    one_line_error(capsys, ["run", "--ego", "t1", "-o", out], "--ego t1", "your own demand")
    (d / "unsorted.rou.xml").write_text(f'<routes><trip id="a" depart="{BEGIN + 9}" from="n00.n01" to="n01.n02"/>'
                                        f'<trip id="b" depart="{BEGIN}" from="n00.n01" to="n01.n02"/></routes>\n')
    one_line_error(capsys, ["run", "--network", str(_config(d, "unsorted.sumocfg", routes="unsorted.rou.xml")),
                            "--ego", "b", "-o", out], "ego b: SUMO skips it", "not sorted by departure time")
    short = _config(d, "short.sumocfg", end=BEGIN + 30)
    one_line_error(capsys, ["run", "--network", str(short), "--ego", "big", "-o", out], "after the configuration's end")
    one_line_error(capsys, ["run", "--network", str(city["cfg"]), "--ego", "big", "--warmup", "5", "-o", out],
                   "--warmup with --ego big")
    one_line_error(capsys, ["stress", "--network", str(city["cfg"]), "--scenarios", "lead-brake-straight",
                            "--planner", "idm", "--ego", "nobody", "-o", out], "lead-brake-straight",
                   "no vehicle 'nobody'")


def test_stress_and_grids_take_the_ego_from_the_demand(city, tmp_path, capsys):
    """`stress --network city.sumocfg --ego VEH_ID`: the intersection scene on the city's clock around that
    vehicle, the adversary a crossing vehicle of the demand; a grid's `ego`, `begin` and `additional` factors are job parameters."""
    out = tmp_path / "stress"
    assert main(["stress", "--network", str(city["cfg"]), "--scenarios", "intersection-grid", "--planner", "idm",
                 "--duration", "2", "--workers", "1", "--ego", "t90", "-o", str(out), "--quiet"]) == 0
    assert "adversary intersection-grid seed 0: t" in capsys.readouterr().out  # which one, and why, per scene
    (rec_path,) = out.glob("runs/*/record.json")
    rec = json.loads(rec_path.read_text())
    assert rec["selection"]["vehicle"] not in (None, "t90"), rec["selection"]  # a crossing vehicle of the demand
    assert rec["selection"]["rule"] == "intersection"
    cfg = json.loads((rec_path.parent / "adv" / "result.json").read_text())["config"]
    assert cfg["ego"]["vehicle"] == "t90" and cfg["begin_s"] == BEGIN
    from scenarios.batch.grid import parse_grid

    grid = {"scenarios": ["nominal"], "networks": [str(city["cfg"])], "routes": [str(city["cfg"])]}
    plain = parse_grid({"grid": grid}, tmp_path / "g.toml").runs
    timed = parse_grid({"grid": {**grid, "ego": ["auto", "t60"], "begin": BEGIN,
                                 "additional": str(city["dir"] / "city.add.xml")}}, tmp_path / "g.toml").runs
    assert [r.params.get("ego") for r in timed] == ["auto", "t60"] and "ego" not in plain[0].params
    assert all(r.params["begin"] == BEGIN for r in timed)
    assert timed[0].identity_params()["additional"].startswith("sha256:")


def test_additional_files_keep_what_drives_and_drop_what_measures(tmp_path):
    """Signal programs, WAUTs, rerouters, calibrators and vTypes stay; detectors, edge data, probes and outputs go
    (a copy in the run directory, paths inside it made absolute); a file without any is loaded as it is."""
    import xml.etree.ElementTree as ET

    from networks.sumocfg import kept_additional

    (tmp_path / "plain.add.xml").write_text('<additional><vType id="bus" length="12"/></additional>\n')
    (tmp_path / "mixed.add.xml").write_text(
        '<additional>\n  <tlLogic id="c" programID="p" offset="0" type="static"><phase duration="5" state="G"/>'
        '</tlLogic>\n  <WAUT refTime="0" id="w" startProg="p"><wautSwitch time="100" to="0"/></WAUT>\n'
        '  <rerouter id="rr" edges="a" file="rr.def.xml"/>\n'
        '  <calibrator id="cal" edge="a" pos="5" output="cal.out.xml" routeProbe="probe"/>\n'
        '  <routeProbe id="probe" edge="a" period="60" file="probe.xml"/>\n'
        '  <e1Detector id="d" lane="a_0" pos="5" period="60" file="d.xml"/>\n'
        '  <laneAreaDetector id="d2" lane="a_0" pos="5" length="20" file="d2.xml"/>\n'
        '  <edgeData id="ed" file="ed.xml"/>\n</additional>\n')
    run = tmp_path / "run"
    run.mkdir()
    plain, mixed = kept_additional(f"{tmp_path / 'plain.add.xml'},{tmp_path / 'mixed.add.xml'}", run)
    assert plain == tmp_path / "plain.add.xml" and mixed.parent == run
    root = ET.parse(mixed).getroot()
    assert [el.tag for el in root] == ["tlLogic", "WAUT", "rerouter", "calibrator"]
    assert root.find("rerouter").get("file") == str(tmp_path / "rr.def.xml")
    assert "output" not in root.find("calibrator").attrib and "routeProbe" not in root.find("calibrator").attrib
