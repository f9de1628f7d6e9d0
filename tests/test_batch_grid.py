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
    ("[grid]\nduration = -4\n", "must be > 0"),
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
    ("[grid]\nscenarios = ['cut-in']\n", "unknown scenario 'cut-in'"),
    ("[batch]\ntimeout_s = 0\n", "timeout_s"),
    ("[grid\n", "not valid TOML"),
]


@pytest.mark.parametrize("text, message", BAD)
def test_malformed_grid_fails_with_one_clear_line(tmp_path, text, message):
    with pytest.raises(UserError) as err:
        load_grid(write(tmp_path, text))
    assert message in str(err.value) and "\n" not in str(err.value)


def test_cli_rejects_a_bad_grid_before_anything_runs(tmp_path):
    grid = write(tmp_path, "[grid]\ntraffic_models = ['idm', 'krauss']\nduration = {min = 5, max = 1, num = 2}\n")
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "sumo_bridge_cli.main", "batch", str(grid), "-o", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "bad range" in lines[0], proc.stderr
    assert not out.exists()
