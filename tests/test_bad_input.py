"""Bad numbers, unwritable outputs and values that cannot work, through the CLI: each is exit 2 and one
stderr line naming the flag or file, refused before any simulation, and nothing already stored changes.

(Corrupt project files are tests/test_bad_files.py; misbehaving planners tests/test_planner_faults.py.)
"""
from __future__ import annotations

import hashlib
import json
import re
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest
import torch

from scenarios.batch.store import ResultStore
from sumo_bridge_cli.main import main

SCENE = Path(__file__).resolve().parents[1] / "scenarios" / "stress" / "library" / "lead-brake-straight.toml"
GUIDANCE = """[guidance]
sampler = "dps"
[[guidance.energy]]
type = "target_speed"
v_low = 5.0
v_high = 10.0
"""

# (argv with {tmp} / {store} / {file} / {dir} placeholders, words the one line must contain)
FLAGS = [
    (["run", "--duration", "nan"], "--duration"),
    (["run", "--duration", "inf"], "--duration"),
    (["run", "--duration", "1e7"], "--duration"),
    (["run", "--duration", "-3"], "--duration"),
    (["run", "--density", "nan"], "--density"),
    (["run", "--density", "1e9"], "--density"),
    (["run", "--flow", "1e12"], "--flow"),
    (["run", "--flow", "-inf"], "--flow"),
    (["run", "--seed", "-1"], "--seed"),
    (["run", "--seed", "1.5"], "--seed"),
    (["run", "--seed", "99999999999"], "--seed"),
    (["run", "--plan-timeout", "0"], "--plan-timeout"),
    (["run", "--timeout", "2", "--plan-timeout", "100"], "--plan-timeout 100 s is more than half of --timeout 2 s"),
    (["run", "--timeout", "2", "--plan-timeout", "1.5", "--scenario", "x.xosc"], "--plan-timeout 1.5 s"),
    (["run", "--timeout", "nan"], "--timeout"),
    (["stress", "--duration", "inf"], "--duration"),
    (["stress", "--seeds", "0"], "--seeds"),
    (["stress", "--seeds", "100000000"], "--seeds"),
    (["stress", "--workers", "0"], "--workers"),
    (["stress", "--timeout", "nan"], "--timeout"),
    (["stress", "--timeout", "-5"], "--timeout"),
    (["stress", "--timeout", "4", "--plan-timeout", "2", "--planner", "idm", "--scenarios", "lead-brake-straight",
      "--duration", "1"], "--plan-timeout) 2 s is more than a quarter"),
    (["render", "{tmp}", "-o", "x.png", "--width", "nan"], "--width"),
    (["render", "{tmp}", "-o", "x.gif", "--fps", "nan"], "--fps"),
    (["render", "{tmp}", "-o", "x.gif", "--fps", "0"], "--fps"),
    (["render", "{tmp}", "-o", "x.png", "--at", "-1"], "--at"),
    (["collect", "-o", "{tmp}/d", "--record", "nan"], "--record"),
    (["collect", "-o", "{tmp}/d", "--record", "5"], "--record"),
    (["collect", "-o", "{tmp}/d", "--sims", "0"], "--sims"),
    (["collect", "-o", "{tmp}/d", "--workers", "0"], "--workers"),
    (["collect", "-o", "{tmp}/d", "--urban", "mixed", "--nuplan-share", "1.5"], "--nuplan-share"),
    (["train", "--data", "{tmp}", "-o", "{tmp}/t", "--lr", "nan"], "--lr"),
    (["train", "--data", "{tmp}", "-o", "{tmp}/t", "--lr", "-1"], "--lr"),
    (["train", "--data", "{tmp}", "-o", "{tmp}/t", "--threads", "0"], "--threads"),
    (["train", "--data", "{tmp}", "-o", "{tmp}/t", "--dim", "0"], "--dim"),
    (["train", "--data", "{tmp}", "-o", "{tmp}/t", "--dim", "30"], "--dim"),
    (["train", "--data", "{tmp}", "-o", "{tmp}/t", "--steps", "0"], "--steps"),
    (["train", "--data", "{tmp}", "-o", "{tmp}/t", "--device", "tpu"], "--device 'tpu': not a torch device"),
    (["train", "--data", "{tmp}", "-o", "{tmp}/t", "--device", "meta"], "--device 'meta': choose cpu or cuda"),
    (["train", "--data", "{tmp}", "-o", "{tmp}/t", "--device", "cpu:7"], "--device 'cpu:7'"),
    (["train", "--data", "{tmp}", "-o", "{tmp}/t", "--device", "cpu:0"], "choose cpu, cuda or cuda:N"),
    (["batch", "{grid}", "-o", "{store}", "--timeout", "nan"], "--timeout"),
    (["batch", "{grid}", "-o", "{store}", "--workers", "0"], "--workers"),
    (["guidance-eval", "--scenes", "0"], "--scenes"),
    (["guidance-eval", "--threads", "-2"], "--threads"),
    (["run", "--bogus-flag"], "--bogus-flag"),
    (["no-such-command"], "no-such-command"),
]

if not torch.cuda.is_available():  # a GPU asked for on a machine without one (this CPU-only torch)
    FLAGS.append((["train", "--data", "{tmp}", "-o", "{tmp}/t", "--device", "cuda"], "sees no CUDA device"))

OUTPUTS = [  # an output that cannot be written is found before any work
    (["run", "--duration", "1", "-o", "{file}"], "{file}"),
    (["run", "--duration", "1", "-o", "{file}/runs"], "{file}"),
    (["stress", "-o", "{file}"], "{file}"),
    (["batch", "{grid}", "-o", "{file}"], "{file}"),
    (["report", "{store}", "-o", "{file}"], "{file}"),
    (["collect", "-o", "{file}"], "{file}"),
    (["guidance-eval", "-o", "{file}"], "{file}"),
    (["train", "--data", "{tmp}", "-o", "{tmp}/t", "--card", "{file}/model.pt"], "--card"),
    (["train", "--data", "{tmp}", "-o", "{file}"], "{file}"),
    (["render", "{tmp}", "-o", "{dir}"], "{dir}"),
    (["convert-nuplan", "{tmp}/map.gpkg", "-o", "{dir}"], "{dir}"),
    (["replay", "{tmp}", "-o", "{file}"], "{file}"),
]

GRIDS = [  # grid files: refused while they are read
    ("", "no [grid] table"),
    ("[grid]\n", "no [grid] table"),
    ("[grid]\nseeds = 100000000\n", "seeds"),
    ("[grid]\nduration = inf\n", "duration"),
    ("[grid]\ndensity = 1e9\n", "density"),
    ("[grid]\nflow = nan\n", "flow"),
    ("[grid]\nego_lane = -1\n", "ego_lane"),
    ("[grid]\ntraffic_models = [{model = \"idm\", tau = nan}]\n", "tau"),
    ("[grid]\ntraffic_models = [{model = \"krauss\", sigma = inf}]\n", "sigma"),
    ('name = "../../x"\n[grid]\nseeds = 1\n', "name"),
    ("[batch]\ntimeout_s = nan\n[grid]\nseeds = 1\n", "timeout_s"),
    ("[grid]\nseeds = {min = 0, max = 1e12, step = 1}\n", "seeds"),
    ("[batch]\nmax_jobs = 2\n[grid]\nseeds = 3\n", "max_jobs"),
    ("[batch]\nmax_jobs = 0\n[grid]\nseeds = 1\n", "max_jobs"),
    ("[batch]\ntimeout_s = 4\nplan_timeout_s = 3\n[grid]\nseeds = 1\nduration = 1\n", "plan_timeout_s (stress: --plan-timeout) 3 s is more than half"),
    ('[batch]\ntimeout_s = 4\nplan_timeout_s = 1.5\n[grid]\nscenarios = ["lead-brake-straight"]\nplanners = ["idm"]\n'
     'duration = 1\n', "more than a quarter of the job timeout of lead-brake-straight"),
]

SCENES = [  # stress scene files: a value its own network cannot offer, or that SUMO would hang on
    ("ego_lane = 1", "ego_lane = 7", "ego_lane 7"),
    ("ego_start = 500.0", "ego_start = 1e9", "ego_start"),
    ("duration = 15.0", "duration = nan", "duration"),
    ("density = 18.0", "density = 1e9", "density"),
    ('lane_change = "lc2013"', 'lane_change = "lc2013"\nmodel_overrides = {tau = nan}', "tau"),
    ('lane_change = "lc2013"', 'lane_change = "lc2013"\nmodel_overrides = {tau = "inf"}', "tau"),
    ("decel = 4.0", "decel = nan", "decel"),
]

GUIDANCES = [  # --guidance files: values that would make every plan fault
    ("v_low = 5.0", "v_low = nan", "v_low"),
    ("v_high = 10.0", "v_high = inf", "v_high"),
    ("v_high = 10.0", "v_high = 10.0\nrows = [99]", "rows"),
    ('type = "target_speed"\nv_low = 5.0\nv_high = 10.0', 'type = "ttc"\nagent = 99', "agent"),
    ('type = "target_speed"\nv_low = 5.0\nv_high = 10.0', 'type = "ttc"\nagent = 20', "row 20"),
    ("v_high = 10.0", "v_high = 10.0\nweight = nan", "weight"),
    ('sampler = "dps"', 'sampler = "dps"\n[guidance.dps]\nlr = nan', "lr"),
]


@pytest.fixture
def places(tmp_path):
    """A file where a directory is expected, a directory where a file is, a store already holding a row."""
    (tmp_path / "file").write_text("in the way\n")
    (tmp_path / "adir").mkdir()
    store = tmp_path / "store"
    with ResultStore(store) as s:
        s.note_grid("earlier", "[grid]\nseeds = 1\n")
    grid = tmp_path / "grid.toml"
    grid.write_text("[grid]\nseeds = 1\nduration = 1\n")
    return {"tmp": str(tmp_path), "file": str(tmp_path / "file"), "dir": str(tmp_path / "adir"),
            "store": str(store), "grid": str(grid)}


def fingerprint(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def refused(argv: list[str], capsys, *words: str) -> str:
    """Run the CLI in-process: exit 2, exactly one stderr line holding `words`, nothing on stdout."""
    rc = main(argv)
    out, err = capsys.readouterr()
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 2, (argv, rc, err)
    assert "Traceback" not in err + out
    assert len(lines) == 1, (argv, err)
    for w in words:
        assert w in lines[0], (argv, lines[0])
    return lines[0]


def _fill(items: list[str], places: dict) -> list[str]:
    return [s.format(**places) for s in items]


@pytest.mark.parametrize("argv, word", FLAGS, ids=[" ".join(a) for a, _ in FLAGS])
def test_a_bad_number_or_flag_is_one_line_naming_it(argv, word, places, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    before = fingerprint(tmp_path)
    refused(_fill(argv, places), capsys, word)
    assert fingerprint(tmp_path) == before


@pytest.mark.parametrize("argv, word", OUTPUTS, ids=[" ".join(a[:1] + a[-2:]) for a, _ in OUTPUTS])
def test_an_unwritable_output_is_refused_before_any_work(argv, word, places, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    before = fingerprint(tmp_path)
    refused(_fill(argv, places), capsys, word.format(**places))
    assert fingerprint(tmp_path) == before


@pytest.mark.parametrize("text, word", GRIDS, ids=[w for _, w in GRIDS])
def test_a_bad_grid_is_refused_and_the_store_is_untouched(text, word, places, capsys, tmp_path):
    grid = tmp_path / "bad.toml"
    grid.write_text(text)
    before = fingerprint(Path(places["store"]))
    refused(["batch", str(grid), "-o", places["store"], "--quiet"], capsys, word)
    assert fingerprint(Path(places["store"])) == before
    assert not (tmp_path.parent / "x").exists()


@pytest.mark.parametrize("old, new, word", SCENES, ids=[w for _, _, w in SCENES])
def test_a_scene_file_that_cannot_work_is_refused(old, new, word, places, capsys, tmp_path, monkeypatch):
    text = SCENE.read_text()
    assert old in text
    (tmp_path / "scene.toml").write_text(text.replace(old, new, 1))
    monkeypatch.chdir(tmp_path)  # a relative scene path is the working directory's, not the output's
    store = Path(places["store"])
    before = fingerprint(store)
    line = refused(["stress", "--scenarios", "scene.toml", "--planner", "idm", "-o", str(store), "--quiet"],
                   capsys, word)
    assert "scene.toml" in line
    assert fingerprint(store) == before


@pytest.mark.parametrize("old, new, word", GUIDANCES, ids=[w for _, _, w in GUIDANCES])
def test_a_guidance_file_that_cannot_work_is_refused_before_the_run(old, new, word, capsys, tmp_path):
    assert old in GUIDANCE
    path = tmp_path / "g.toml"
    path.write_text(GUIDANCE.replace(old, new, 1))
    out = tmp_path / "runs"
    line = refused(["run", "--planner", "diffusion-dit", "--guidance", str(path), "--duration", "1", "-o", str(out),
                    "--quiet"], capsys, word)
    assert "g.toml" in line
    assert not any(out.iterdir()) if out.exists() else True


def test_gui_without_a_display_is_one_line_at_once(capsys, tmp_path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    refused(["run", "--gui", "--duration", "1", "-o", str(tmp_path / "runs")], capsys, "--gui", "display")
    assert not (tmp_path / "runs").exists()


def test_the_job_limit_is_raised_by_the_grid(tmp_path):
    from scenarios.batch import load_grid

    grid = tmp_path / "big.toml"
    grid.write_text("[batch]\nmax_jobs = 200000\n[grid]\nseeds = 150000\n")
    assert len(load_grid(grid).runs) == 150_000


# --- shared inputs of a batch, checked before any worker; OpenSCENARIO files; route files -------

def _net(path: Path, length: float, lanes: int = 2, allow: str | None = None) -> Path:
    """A one-edge network of `length` m built by netconvert (allow: the classes its lanes admit)."""
    from networks.sumo_tools import run_tool

    d = path.parent
    (d / "n.nod.xml").write_text(f'<nodes><node id="a" x="0" y="0"/><node id="b" x="{length}" y="0"/></nodes>\n')
    extra = f' allow="{allow}"' if allow else ""
    (d / "e.edg.xml").write_text(f'<edges><edge id="road" from="a" to="b" numLanes="{lanes}" speed="13.9"{extra}/>'
                                 "</edges>\n")
    run_tool("netconvert", ["--node-files", "n.nod.xml", "--edge-files", "e.edg.xml", "-o", path.name], cwd=d)
    return path


ROUTES = """<routes>
  <vType id="car" vClass="passenger"/>
  <route id="r0" edges="{edges}"/>
  <vehicle id="v0" type="car" route="r0" depart="0"/>
</routes>
"""


def test_a_route_file_naming_a_missing_edge_or_no_vehicle_is_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.rou.xml"
    bad.write_text(ROUTES.format(edges="main.0 nowhere"))
    empty = tmp_path / "empty.rou.xml"
    empty.write_text("<routes/>\n")
    types = tmp_path / "types.rou.xml"
    types.write_text('<routes><vType id="car"/></routes>\n')
    out = tmp_path / "runs"
    refused(["run", "--routes", str(bad), "--duration", "1", "-o", str(out), "--quiet"], capsys,
            "bad.rou.xml", "'nowhere'", 'route id="r0"')
    refused(["run", "--routes", str(empty), "--duration", "1", "-o", str(out), "--quiet"], capsys,
            "empty.rou.xml", "defines no vehicles")
    refused(["run", "--routes", f"{types},{empty}", "--duration", "1", "-o", str(out), "--quiet"], capsys,
            "types.rou.xml", "defines no vehicles")
    refused(["stress", "--routes", str(bad), "--planner", "idm", "--scenarios", "lead-brake-straight", "--duration",
             "1", "-o", str(tmp_path / "s"), "--quiet"], capsys, "bad.rou.xml", "'nowhere'")
    assert not out.exists() or not any(out.iterdir())
    assert not (tmp_path / "s" / "runs").exists() or not any((tmp_path / "s" / "runs").iterdir())


def test_a_network_without_a_car_road_is_refused_before_any_stress_job(tmp_path, capsys):
    net = _net(tmp_path / "paths.net.xml", 200.0, allow="pedestrian bicycle")
    refused(["stress", "--network", str(net), "--planner", "idm", "--scenarios", "lead-brake-straight",
             "--duration", "1", "-o", str(tmp_path / "s"), "--quiet"], capsys, "paths.net.xml",
            "no road a passenger may drive")
    assert not (tmp_path / "s" / "runs").exists() or not any((tmp_path / "s" / "runs").iterdir())


def test_a_corrupt_adversary_checkpoint_is_refused_before_any_stress_job(tmp_path, capsys, monkeypatch):
    (tmp_path / "bad.pt").write_bytes(b"\x80\x02 not a checkpoint" * 50)
    text = SCENE.read_text().replace('decoder = "dit"', 'decoder = "dit"\nweights = "bad.pt"', 1)
    (tmp_path / "scene.toml").write_text(text)
    monkeypatch.chdir(tmp_path)
    refused(["stress", "--scenarios", "scene.toml", "--planner", "idm", "--duration", "1", "-o", str(tmp_path / "s"),
             "--quiet"], capsys, "bad.pt", "[adversary] weights")
    refused(["stress", "--scenarios", "lead-brake-straight", "--planner", f"diffusion-dit@{tmp_path / 'bad.pt'}",
             "--duration", "1", "-o", str(tmp_path / "s"), "--quiet"], capsys, "bad.pt", "planner diffusion-dit@")
    assert not (tmp_path / "s" / "runs").exists() or not any((tmp_path / "s" / "runs").iterdir())


def test_a_short_road_clamps_the_ego_with_warnings_on_stderr(tmp_path, capsys):
    net = _net(tmp_path / "short.net.xml", 40.0, lanes=1)
    out = tmp_path / "runs"
    assert main(["run", "--network", str(net), "--duration", "1", "--quiet", "-o", str(out)]) == 0
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    (result,) = out.glob("*/result.json")
    warnings = json.loads(result.read_text())["warnings"]
    assert len(warnings) == 2 and any("ego_start" in w for w in warnings) and any("ego_lane" in w for w in warnings)
    assert err == [f"sumo-bridge: warning: {w}" for w in warnings]


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> Path:
    """An OpenSCENARIO file `sumo-bridge export` wrote from a real 1 s run."""
    root = tmp_path_factory.mktemp("xosc")
    assert main(["run", "--duration", "1", "--quiet", "-o", str(root / "runs")]) == 0
    (run,) = (root / "runs").iterdir()
    assert main(["export", str(run), "-o", str(root / "scenario")]) == 0
    return root / "scenario" / "scenario.xosc"


def _stop_at(value: str) -> Callable[[str], str]:
    def edit(text: str) -> str:
        head, sep, tail = text.rpartition('<SimulationTimeCondition value="')  # the storyboard's stop trigger
        return head + sep + value + tail[tail.index('"'):]

    return edit


def _ego_x(value: str) -> Callable[[str], str]:
    def edit(text: str) -> str:
        head, sep, tail = text.partition('<Private entityRef="ego">')
        tail = re.sub(r'<WorldPosition x="[^"]*"', f'<WorldPosition x="{value}"', tail, count=1)
        return head + sep + tail

    return edit


XOSC = [  # (case, edit of the exported text, words of the one line)
    ("no-bounding-box", lambda t: re.sub(r"<BoundingBox>.*?</BoundingBox>", "", t, count=1, flags=re.S),
     "vehicle ego has no BoundingBox"),
    ("stop-at-1e9", _stop_at("1e9"), "1e9"),
    ("stop-at-nan", _stop_at("nan"), "nan"),
    ("stop-at-minus-5", _stop_at("-5"), "-5"),
    ("seed-nan", lambda t: re.sub(r'name="Seed" parameterType="int" value="[^"]*"',
                                  'name="Seed" parameterType="int" value="nan"', t), "Seed"),
    ("seed-1e30", lambda t: re.sub(r'name="Seed" parameterType="int" value="[^"]*"',
                                   'name="Seed" parameterType="int" value="1e30"', t), "Seed"),
    ("ego-x-nan", _ego_x("nan"), "x = nan"),
    ("version-1.99", lambda t: t.replace('revMinor="2"', 'revMinor="99"', 1), "OpenSCENARIO 1.99"),
]


@pytest.mark.parametrize("case, edit, word", XOSC, ids=[c for c, _, _ in XOSC])
def test_an_openscenario_file_that_cannot_be_replayed_is_one_line(case, edit, word, exported, tmp_path, capsys):
    bad = tmp_path / exported.name
    text = exported.read_text()
    assert edit(text) != text
    bad.write_text(edit(text))
    shutil.copy(exported.parent / "road.xodr", tmp_path / "road.xodr")
    line = refused(["run", "--scenario", str(bad), "-o", str(tmp_path / "runs"), "--quiet"], capsys, str(bad))
    assert word in line, line
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


@pytest.mark.parametrize("flag", [["--network", "highway-2lane"], ["--duration", "5"], ["--seed", "3"],
                                  ["--density", "10"]], ids=lambda f: f[0])
def test_a_scene_flag_beside_a_scenario_file_is_refused(flag, exported, tmp_path, capsys):
    refused(["run", "--scenario", str(exported), *flag, "-o", str(tmp_path / "runs"), "--quiet"], capsys,
            flag[0], "does not apply to a scenario replay")
