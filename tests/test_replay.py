"""sumo-gui replay: the FCD holds every vehicle, and SUMO replays the run from it exactly."""
from __future__ import annotations

import sumolib
import pytest

from scenarios.replay import ADV_TYPE, check_replay, parse_fcd, write_replay
from sumo_bridge.runlog import RunLog
from sumo_bridge_cli.main import main
from tests.render_helpers import make_run, with_adversary

pytestmark = pytest.mark.slow  # SUMO scenes, diffusion sampling or training: -m 'not slow' skips them


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return make_run(tmp_path_factory.mktemp("replay-run"))


def test_fcd_parses_with_sumolib_and_holds_every_vehicle(run_dir):
    log = RunLog.load(run_dir / "runlog.npz")
    ids = {v.id for ts in sumolib.xml.parse(str(run_dir / "fcd.xml"), "timestep") if ts.hasChild("vehicle")
           for v in ts.getChild("vehicle") if not v.id.startswith("ghost.")}
    assert ids == {str(a) for a in log.agent_ids}
    times, types = parse_fcd(run_dir / "fcd.xml")
    assert set(types) == ids and types["ego"] == "ego"
    assert len(times) >= log.num_steps


def test_sumo_replays_every_vehicle_where_it_was(run_dir):
    files = write_replay(run_dir)
    assert files.config.parent == run_dir and files.view.is_file()
    res = check_replay(files, run_dir / "fcd.xml")
    assert res.missing == [] and res.vehicles == len(RunLog.load(run_dir / "runlog.npz").agent_ids)
    assert res.records > 100 and res.max_error_m < 0.01


def test_adversary_gets_its_own_colour(run_dir, tmp_path):
    run, a = with_adversary(run_dir, tmp_path / "adv", k=30)
    files = write_replay(run, tmp_path / "replay")
    assert files.fcd.name == "replay.fcd.xml" and ADV_TYPE in (tmp_path / "replay" / "replay.types.add.xml").read_text()
    adv_id = str(RunLog.load(run_dir / "runlog.npz").agent_ids[a])
    assert parse_fcd(files.fcd)[1][adv_id] == ADV_TYPE
    res = check_replay(files, run / "fcd.xml", until=1.0)
    assert res.missing == [] and res.max_error_m < 0.01


def test_replay_cli_prints_the_command(run_dir, capsys):
    assert main(["replay", str(run_dir), "--quiet"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert out == [f"sumo-gui -c {run_dir / 'replay.sumocfg'}"]


def test_replay_bad_input(run_dir, tmp_path, capsys, monkeypatch):
    def one_line(argv, word):
        assert main(argv) == 2
        err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
        assert len(err) == 1 and word in err[0], err

    one_line(["replay", str(tmp_path)], "not a run directory")
    blocker = tmp_path / "file"
    blocker.write_text("")
    one_line(["replay", str(run_dir), "-o", str(blocker / "x")], "cannot write")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    one_line(["replay", str(run_dir), "--gui", "--quiet"], "display")
