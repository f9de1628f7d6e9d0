"""Grid files: expansion, identity hashing, and malformed grids failing before anything runs."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from networks.errors import UserError
from scenarios.batch import load_grid
from scenarios.batch.identity import config_hash
from scenarios.batch.values import expand
from scenarios.grids import example_grid
from sumo_bridge_cli.main import main

ROOT = Path(__file__).resolve().parents[1]


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "grid.toml"
    path.write_text(text)
    return path


def test_example_grid_parses():
    grid = load_grid(example_grid())
    assert grid.name == "example" and len(grid.runs) > 10
    labels = {r.traffic.label for r in grid.runs}
    assert {"idm", "krauss", "idm(tau=1.0)", "idm(tau=2.0)"} <= labels
    assert any(r.network.kind == "family" and dict(r.network.params)["lanes"] == 4 for r in grid.runs)


def test_expansion_is_the_cartesian_product(tmp_path):
    grid = load_grid(write(tmp_path, """
[grid]
planners = ["idm", "keep-lane"]
networks = ["highway-2lane", {family = "highway", lanes = [2, 3], curvature = ["straight", "s-curve"]}]
traffic_models = ["krauss", {model = "idm", tau = {min = 1.0, max = 2.0, num = 3}}]
seeds = [0, 5]
duration = [4, 8.0]
"""))
    assert len(grid.runs) == 2 * 5 * 4 * 2 * 2
    assert {r.params["seed"] for r in grid.runs} == {0, 5}
    assert {r.params["duration"] for r in grid.runs} == {4.0, 8.0}
    assert {r.traffic.vtype_overrides().get("tau") for r in grid.runs} == {None, "1.0", "1.5", "2.0"}


def test_ranges():
    assert expand("x", {"min": 1, "max": 2, "step": 0.5}) == [1.0, 1.5, 2.0]
    assert expand("x", {"min": 2, "max": 5, "samples": 50, "seed": 1}, integer=True) == \
        expand("x", {"min": 2, "max": 5, "samples": 50, "seed": 1}, integer=True)
    assert set(expand("x", {"min": 2, "max": 5, "samples": 50}, integer=True)) <= {2, 3, 4, 5}
    assert expand("x", [3, 3, 4]) == [3, 4]


def test_hash_is_canonical_and_covers_the_configuration(tmp_path):
    from scenarios.batch.driver import plan

    a = plan(load_grid(write(tmp_path, '[grid]\nduration = 4\nseeds = [0, 1]\n')))
    b = plan(load_grid(write(tmp_path, '[grid]\nseeds = [1, 0]\nduration = 4.0\n')))
    assert {p.hash for p in a} == {p.hash for p in b} and len(a) == 2
    c = plan(load_grid(write(tmp_path, '[grid]\nduration = 4\nseeds = [0, 1]\ndensity = 18.5\n')))
    assert not {p.hash for p in a} & {p.hash for p in c}
    assert config_hash({"a": 1, "b": [1, 2]}) == config_hash({"b": [1, 2], "a": 1})


BAD = [
    ("[grid]\nspeedz = [1]\n", "unknown factor 'speedz'"),
    ("[grid]\nseed = 3\n", "unknown factor 'seed'"),
    ("[grdi]\nseeds = 3\n", "unknown key 'grdi'"),
    ("[grid]\ntraffic_models = []\n", "traffic_models: is empty"),
    ("[grid]\nplanners = []\n", "planners: is empty"),
    ("[grid]\nnetworks = []\n", "networks: is empty"),
    ("[grid]\nduration = {min = 10, max = 2, num = 3}\n", "bad range: min 10 > max 2"),
    ("[grid]\ndensity = {min = 1, max = 2, step = -1}\n", "step -1 must be > 0"),
    ("[grid]\ndensity = {min = 1, max = 2}\n", "exactly one of num, step or samples"),
    ("[grid]\ndensity = {min = 1, max = 2, num = 0}\n", "num=0 must be an integer >= 1"),
    ("[grid]\nduration = -4\n", "must be a finite number > 0"),
    ("[grid]\nseeds = 0\n", "seeds"),
    ("[grid]\ntraffic_models = ['idmm']\n", "unknown traffic model 'idmm'"),
    ("[grid]\ntraffic_models = [{model = 'idm', tua = 1.0}]\n", "did you mean 'tau'"),
    ("[grid]\nlane_change = 'lc2099'\n", "unknown lane-change model"),
    ("[grid]\nnetworks = ['highway-9lane']\n", "unknown network 'highway-9lane'"),
    ("[grid]\nnetworks = ['missing.net.xml']\n", "network file not found"),
    ("[grid]\nnetworks = [{family = 'highway', lanes = [2, 9]}]\n", "lanes=9"),
    ("[grid]\nnetworks = [{family = 'highway', lanez = 2}]\n", "unknown highway parameter 'lanez'"),
    ("[grid]\nnetworks = [{family = 'motorway'}]\n", "family='motorway'"),
    ("[grid]\nnetworks = [{family = 'highway', length = {min = 500, max = 100, num = 2}}]\n", "min 500 > max 100"),
    ("[grid]\nplanners = ['no_such_module:Planner']\n", "cannot import planner module"),
    ("[grid]\nscenarios = ['cut-inn']\n", "unknown stress scenario 'cut-inn'"),
    ("[grid]\nscenarios = ['nope/*.toml']\n", "match no file"),
    ("[grid]\nscenarios = ['nominal']\nwarmup = 2.0\n", "does not apply to scenarios nominal"),
    ("[grid]\nplanners = ['idm']\nguidance = ['missing.toml']\n", "guidance file"),
    ("[batch]\ntimeout_s = 0\n", "timeout_s"),
    ("[grid\n", "not valid TOML"),
    ('name = "../../x"\n', "must be letters, digits"),
    ("[grid]\nseeds = 100000000\n", "split the grid"),
]


@pytest.mark.parametrize("text, message", BAD)
def test_malformed_grid_fails_with_one_clear_line(tmp_path, text, message):
    with pytest.raises(UserError) as err:
        load_grid(write(tmp_path, text))
    assert message in str(err.value) and "\n" not in str(err.value)


def assert_refused(grid: Path, message: str) -> None:
    """`sumo-bridge batch GRID` exits 2 with one line naming `message`, before anything is written."""
    out = grid.parent / "out"
    proc = subprocess.run([sys.executable, "-m", "sumo_bridge_cli.main", "batch", str(grid), "-o", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert not out.exists()


def test_cli_rejects_a_bad_grid_before_anything_runs(tmp_path):
    assert_refused(write(tmp_path, "[grid]\ntraffic_models = ['idm', 'krauss']\nduration = {min = 5, max = 1, num = 2}\n"),
                   "bad range")


SCENE = """
name = "my-cut-in"
[scene]
network = "highway-3lane"
traffic_model = "krauss"
model_overrides = { tau = 1.4 }
density = 11.0
ego_lane = 2
[adversary]
rule = "cut_in"
[guidance]
sampler = "dps"
[[guidance.energy]]
type = "lane_change"
"""


def _scene_grid(tmp_path: Path, factors: str, scene: str = SCENE) -> list:
    (tmp_path / "scenes").mkdir(exist_ok=True)
    (tmp_path / "scenes" / "mine.toml").write_text(scene)
    return load_grid(write(tmp_path, '[grid]\nscenarios = ["scenes/*.toml", "combined-straight"]\n' + factors)).runs


def test_a_stress_scene_keeps_its_own_values_unless_the_grid_sets_them(tmp_path):
    own = {r.scenario: r for r in _scene_grid(tmp_path, "")}
    assert set(own) == {"my-cut-in", "combined-straight"}
    mine = own["my-cut-in"]
    assert (mine.traffic.model, mine.traffic.vtype_overrides(), mine.params["density"], mine.params["ego_lane"]) \
        == ("krauss", {"tau": "1.4"}, 11.0, 2)
    assert own["combined-straight"].traffic.model == "idm" and own["combined-straight"].params["density"] == 15.0
    swept = _scene_grid(tmp_path, 'traffic_models = ["w99", "eidm"]\ndensity = 20.0\nnetworks = ["highway-2lane"]\n')
    assert len(swept) == 4
    assert {r.traffic.label for r in swept} == {"w99", "eidm"}  # the factor replaces model and overrides
    assert all(r.params["density"] == 20.0 and r.network.value == "highway-2lane" for r in swept)
    assert all(r.params["ego_lane"] == 2 for r in swept if r.scenario == "my-cut-in")  # clamped when run


def test_stress_identity_covers_the_parsed_scene_and_the_weights(tmp_path):
    from scenarios.batch.driver import plan

    jobs = plan(load_grid(write(tmp_path, '[grid]\nscenarios = ["combined-straight"]\nplanners = ["idm", "diffusion-dit"]\n')))
    dit = next(p for p in jobs if p.spec.planner == "diffusion-dit")
    idm = next(p for p in jobs if p.spec.planner == "idm")
    assert set(dit.config["checkpoints"]) == {"ego:dit.pt", "adversary"} and set(idm.config["checkpoints"]) == {"adversary"}
    assert dit.scene_key == idm.scene_key != dit.hash  # one rollout serves both planners
    # a comment or description changes nothing; the guidance does
    src = (Path(__file__).resolve().parents[1] / "scenarios/stress/library/combined-straight.toml").read_text()
    (tmp_path / "a.toml").write_text(src.replace("description =", "# a comment\ndescription = 'x' #"))
    (tmp_path / "b.toml").write_text(src.replace("decel = 4.0", "decel = 5.0"))
    same, other = (plan(load_grid(write(tmp_path, f'[grid]\nscenarios = ["{n}.toml"]\n')))[0] for n in "ab")
    assert same.hash == idm.hash and other.hash != idm.hash and other.scene_key == idm.scene_key


def test_two_scenes_of_one_name_and_bad_scene_files_fail_before_running(tmp_path, capsys):
    (tmp_path / "scenes").mkdir()
    (tmp_path / "scenes" / "a.toml").write_text(SCENE)
    (tmp_path / "scenes" / "b.toml").write_text(SCENE)
    with pytest.raises(UserError, match="two scene files are named 'my-cut-in'"):
        load_grid(write(tmp_path, '[grid]\nscenarios = ["scenes/*.toml"]\n'))
    (tmp_path / "bad.toml").write_text(SCENE.replace("density = 11.0", "densty = 11.0"))
    for text, message in (('[grid]\nscenarios = ["nominal", "bad.toml"]\n', "densty"),
                          ('[grid]\nscenarios = ["no-such-scene"]\n', "unknown stress scenario")):
        out = tmp_path / "out"
        assert main(["batch", str(write(tmp_path, text)), "-o", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0] and not out.exists()


def test_a_timeout_that_is_not_a_number_is_refused(tmp_path, capsys):
    grid = write(tmp_path, "[grid]\nduration = 1\n")
    for value in ("nan", "inf", "-3"):
        assert main(["batch", str(grid), "-o", str(tmp_path / "out"), "--timeout", value]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--timeout" in err[0]
    assert not (tmp_path / "out" / "results.sqlite").exists()


def test_a_grid_named_by_its_file_gets_a_directory_name(tmp_path):
    path = tmp_path / "my sweep (v2).toml"
    path.write_text("[grid]\nduration = 1\n")
    assert load_grid(path).name == "my-sweep-v2"
