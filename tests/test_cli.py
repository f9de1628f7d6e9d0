"""Bad input on the command line: one clear line naming the problem, exit code 2, no traceback."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow  # SUMO scenes, diffusion sampling or training: -m 'not slow' skips them


def _cli(*args, cwd=None):
    env = {**os.environ}
    return subprocess.run([sys.executable, "-m", "sumo_bridge_cli", *args], capture_output=True, text=True,
                          cwd=cwd, env=env, timeout=300)


def _assert_user_error(proc, *words):
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = [l for l in proc.stderr.splitlines() if l.strip()]
    assert len(lines) == 1, proc.stderr
    for w in words:
        assert w in lines[0], lines[0]


def test_help_everywhere():
    for args in ([], ["run"]):
        proc = _cli(*args, "--help")
        assert proc.returncode == 0 and "usage" in proc.stdout


def test_unknown_network_preset(tmp_path):
    _assert_user_error(_cli("run", "--network", "highway-9lane", "-o", str(tmp_path)), "highway-9lane", "highway-3lane")


def test_missing_network_file(tmp_path):
    _assert_user_error(_cli("run", "--network", str(tmp_path / "nope.net.xml"), "-o", str(tmp_path)), "nope.net.xml")


def test_malformed_network_file(tmp_path):
    bad = tmp_path / "bad.net.xml"
    bad.write_text("<net><edge id='e' ")
    _assert_user_error(_cli("run", "--network", str(bad), "-o", str(tmp_path)), "bad.net.xml")


def test_unknown_planner(tmp_path):
    _assert_user_error(_cli("run", "--planner", "telepathy", "-o", str(tmp_path)), "telepathy", "idm")


def test_unloadable_planner_class(tmp_path):
    _assert_user_error(_cli("run", "--planner", "planners.idm:NoSuchPlanner", "-o", str(tmp_path)), "NoSuchPlanner")


def test_unknown_traffic_model(tmp_path):
    _assert_user_error(_cli("run", "--traffic-model", "telekinesis", "-o", str(tmp_path)), "telekinesis", "idm")


def test_unknown_lane_change_model(tmp_path):
    _assert_user_error(_cli("run", "--lane-change", "lc1999", "-o", str(tmp_path)), "lc1999", "sl2015")


def test_unwritable_output_directory(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    _assert_user_error(_cli("run", "--duration", "1", "-o", str(blocker / "runs")), "output directory")


@pytest.mark.parametrize("flag,value", [("--duration", "-3"), ("--density", "-1")])
def test_bad_numbers(tmp_path, flag, value):
    _assert_user_error(_cli("run", flag, value, "-o", str(tmp_path)), flag)


def test_run_prints_score_table(tmp_path):
    proc = _cli("run", "--duration", "4", "--quiet", "-o", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    assert "score (x100)" in proc.stdout and "run directory" in proc.stdout
    runs = list(tmp_path.iterdir())
    assert len(runs) == 1 and {p.name for p in runs[0].iterdir()} >= {"result.json", "runlog.npz", "fcd.xml"}


def test_guidance_file_checks(tmp_path):
    _assert_user_error(_cli("run", "--guidance", str(tmp_path / "none.toml"), "-o", str(tmp_path)), "none.toml")
    toml = tmp_path / "g.toml"
    toml.write_text("[guidance]\nsampler = 'dps'\n")
    _assert_user_error(_cli("run", "--planner", "idm", "--guidance", str(toml), "-o", str(tmp_path)), "diffusion")
