"""Planners in another process: `--planner remote://HOST:PORT` against real servers over real sockets.

The Python server (examples/remote_planner/serve.py) and the C one (examples/remote_planner/lane_follow.c,
where a C compiler exists) run as subprocesses; every run is a real SUMO run. Faults of the server - an
error answer, a plan past its budget, a process that dies mid-run - go through the run's PlannerGuard.
"""
from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from sumo_bridge_cli.main import main

from .cli_helpers import one_line_error

pytestmark = pytest.mark.slow  # SUMO scenes

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples" / "remote_planner"
FAULTY = "tests.faulty_planners"


class Server:
    """A planner server subprocess that printed `listening on HOST:PORT`."""

    def __init__(self, argv: list[str]):
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        line: list[str] = []
        reader = threading.Thread(target=lambda: line.append(self.proc.stdout.readline()), daemon=True)
        reader.start()
        reader.join(30.0)
        if not line or not line[0].startswith("listening on "):
            self.stop()
            raise AssertionError(f"server did not start: {line} {self.proc.stderr.read()}")
        self.port = int(line[0].rsplit(":", 1)[1])
        self.spec = f"remote://127.0.0.1:{self.port}"

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)


@pytest.fixture
def serve():
    servers: list[Server] = []

    def start(planner: str) -> Server:
        servers.append(Server([sys.executable, str(EXAMPLES / "serve.py"), "--port", "0", "--planner", planner]))
        return servers[-1]

    yield start
    for s in servers:
        s.stop()


def _run(out: Path, planner: str, *flags: str) -> tuple[dict, Path]:
    assert main(["run", "--duration", "3", "--quiet", "-o", str(out), "--planner", planner, *flags]) == 0
    (result,) = out.glob("*/result.json")
    return json.loads(result.read_text()), result.parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_remote_idm_run_is_the_in_process_run(serve, tmp_path):
    """The wire loses nothing: the same IDM planner behind a socket drives the same run, to the bit; the run's
    exported scenario replays under the same server."""
    server = serve("idm")
    remote, remote_dir = _run(tmp_path / "remote", server.spec)
    local, local_dir = _run(tmp_path / "local", "idm")
    assert remote["planner_faults"] == 0 and remote["events"] == local["events"]
    assert remote["metrics"] == local["metrics"] and remote["config"]["planner"] == server.spec
    a, b = np.load(remote_dir / "runlog.npz"), np.load(local_dir / "runlog.npz")
    for key in ("x", "y", "heading", "speed", "ego_plan"):
        assert np.array_equal(a[key], b[key], equal_nan=True), key

    # an exported scenario replays with the same server (its road is another network: sent on first use)
    assert main(["export", str(remote_dir), "-o", str(tmp_path / "exported"), "--background", "near"]) == 0
    assert main(["run", "--scenario", str(tmp_path / "exported" / "scenario.xosc"), "--planner", server.spec,
                 "-o", str(tmp_path / "replay"), "--quiet"]) == 0
    (replay,) = (tmp_path / "replay").glob("*/result.json")
    replay = json.loads(replay.read_text())
    assert replay["planner_faults"] == 0 and replay["end_reason"] == "duration" and replay["duration_s"] > 2.5


@pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler here")
def test_the_c_lane_follow_server_drives_a_run_and_a_stress_job(tmp_path):
    compiler = shutil.which("cc") or shutil.which("gcc")
    binary = tmp_path / "lane_follow"
    subprocess.run([compiler, "-O2", "-o", str(binary), str(EXAMPLES / "lane_follow.c"), "-lm"], check=True)
    server = Server([str(binary), "--port", "0"])
    try:
        r, run_dir = _run(tmp_path / "out", server.spec)
        assert main(["stress", "--planner", server.spec, "--scenarios", "lead-brake-straight", "--seeds", "1",
                     "--workers", "1", "-o", str(tmp_path / "stress"), "--quiet"]) == 0
    finally:
        server.stop()
    assert r["planner_faults"] == 0 and r["end_reason"] == "duration"
    assert r["metrics"]["ego_progress_m"] > 30.0, r["metrics"]  # it drove at its starting speed along its lane
    log = np.load(run_dir / "runlog.npz")
    plans = log["ego_plan"]
    assert np.isfinite(plans[:, :, 0]).all() and np.ptp(plans[-1, :, 0]) > 50.0  # 8 s plans, not a fallback
    from scenarios.batch import ResultStore

    with ResultStore(tmp_path / "stress") as store:
        rows = store.rows()
    (row,) = rows
    assert row["status"] == "done" and row["summary"]["no_adv.score"] > 90.0, row["error"]
    results = [json.loads(p.read_text()) for p in (tmp_path / "stress").rglob("result.json")]
    assert len(results) == 2 and all(r["planner_faults"] == 0 for r in results)  # No-Adv and Adv, planned in C


def test_server_faults_go_through_the_planner_guard(serve, tmp_path):
    """An error answer is a planner fault per plan; a plan past the budget one timeout; a server whose process
    dies mid-run one fault, then the fallback; every run ends with its result."""
    raising = serve(f"{FAULTY}:RaisesSometimes")
    r, _ = _run(tmp_path / "raises", raising.spec)
    faults = [e for e in r["events"] if e["kind"] == "planner_fault"]
    assert len(faults) >= 2 and all("planner exploded" in e["error"] for e in faults)
    assert r["end_reason"] == "duration"

    slow = serve(f"{FAULTY}:SleepsForever")
    r, _ = _run(tmp_path / "slow", slow.spec, "--plan-timeout", "0.3")
    (event,) = [e for e in r["events"] if e["kind"].startswith("planner_")]
    assert event["kind"] == "planner_timeout" and event["budget_s"] == 0.3 and r["end_reason"] == "duration"

    dying = serve(f"{FAULTY}:KillsItsProcess")
    r, _ = _run(tmp_path / "dies", dying.spec)
    (event,) = [e for e in r["events"] if e["kind"].startswith("planner_")]
    assert event["kind"] == "planner_fault" and "connection closed" in event["error"], event
    assert r["end_reason"] == "duration" and r["duration_s"] >= 2.8
    assert dying.proc.wait(10) == 3


def test_an_address_that_does_not_answer_is_one_line_before_any_simulation(capsys, tmp_path):
    dead = f"remote://127.0.0.1:{_free_port()}"
    one_line_error(capsys, ["run", "--quiet", "-o", str(tmp_path / "run"), "--planner", dead], dead,
                   "no planner server answers")
    one_line_error(capsys, ["run", "--quiet", "-o", str(tmp_path / "run"), "--planner", "remote://nowhere"],
                   "remote://HOST:PORT")
    one_line_error(capsys, ["stress", "--quiet", "-o", str(tmp_path / "stress"), "--planner", f"idm,{dead}"],
                   dead.removeprefix("remote://"), "no planner server answers")
    grid = tmp_path / "grid.toml"
    grid.write_text(f'[grid]\nplanners = ["idm", "{dead}"]\nduration = 2\n')
    one_line_error(capsys, ["batch", str(grid), "-o", str(tmp_path / "batch"), "--quiet"], "planners[1]",
                   dead.removeprefix("remote://"))
    assert not (tmp_path / "run").exists() or not any((tmp_path / "run").iterdir())
    assert not (tmp_path / "batch" / "results.sqlite").exists()

    with socket.socket() as listener:  # something answers, but not a planner: one line too
        listener.bind(("127.0.0.1", 0))
        listener.listen()

        def http() -> None:
            conn, _ = listener.accept()
            conn.recv(64)
            conn.sendall(b"HTTP/1.0 400 Bad Request\r\n\r\n")
            conn.close()

        threading.Thread(target=http, daemon=True).start()
        one_line_error(capsys, ["run", "--quiet", "-o", str(tmp_path / "run"), "--planner",
                                f"remote://127.0.0.1:{listener.getsockname()[1]}"], "no planner of this bridge")


def test_batch_workers_share_one_server(serve, tmp_path):
    """A remote planner is a grid factor like any other; two workers run it at once, each on its own
    connection, and each job matches the same planner in process."""
    server = serve("idm")
    grid = tmp_path / "grid.toml"
    grid.write_text(f'[grid]\nplanners = ["idm", "{server.spec}"]\nseeds = 2\nduration = 2\n')
    assert main(["batch", str(grid), "-o", str(tmp_path / "out"), "--workers", "2", "--quiet"]) == 0
    from scenarios.batch import ResultStore

    with ResultStore(tmp_path / "out") as store:
        rows = store.rows()
    assert len(rows) == 4 and all(r["status"] == "done" for r in rows), [r["error"] for r in rows]
    by = {(r["planner"], r["seed"]): r["summary"] for r in rows}
    for seed in (0, 1):
        assert by[(server.spec, seed)]["score"] == by[("idm", seed)]["score"]
        assert by[(server.spec, seed)]["planner_faults"] == 0


def test_every_message_matches_the_schema():
    """The schema in the repository is the one the code speaks (hello to trajectory)."""
    jsonschema = pytest.importorskip("jsonschema")
    from networks.lanemap import LaneMap
    from networks.presets import resolve_network
    from planners.remote import protocol as wire
    from sumo_bridge.observation import AGENT_FEATURES, LANE_FEATURES, STATIC_FEATURES, Observation
    from sumo_bridge.planner import PlannerContext, braking_fallback
    from sumo_bridge.vehicle import VehicleParams

    schema = json.loads(wire.SCHEMA.read_text())
    validator = jsonschema.Draft202012Validator(schema)
    net = resolve_network("highway-3lane")
    lm = LaneMap.from_net(net)
    ctx = PlannerContext(net_path=Path(net), lanemap=lm, route_edges=["e"], route_lanes=np.arange(3), dt=0.1,
                         vehicle=VehicleParams(), seed=7, role="ego")
    obs = Observation(np.zeros((2, 3, AGENT_FEATURES)), np.ones(2, bool), ["a", "b"], np.zeros((4, 5, LANE_FEATURES)),
                      np.zeros((4, 1)), np.zeros((4, 1), bool), np.ones(4, bool), np.zeros((2, 5, LANE_FEATURES)),
                      np.ones(2, bool), np.zeros((1, STATIC_FEATURES)), np.zeros(1, bool), np.zeros(4), np.zeros(3),
                      signals=np.zeros(2, np.int8))
    messages = [wire.hello(), wire.hello("idm"), wire.context_message(ctx, "0" * 64),
                {"type": "need_network", "sha256": "0" * 64},
                {"type": "network", "name": "n.net.xml", "sha256": "0" * 64, "content": b"<net/>"},
                {"type": "ready", "observation_config": obs.config.to_dict()}, {"type": "ready", "observation_config": None},
                wire.observation_message(obs), wire.trajectory_message(braking_fallback(10.0), np.zeros((2, 80, 2))),
                {"type": "error", "message": "no"}]
    for message in messages:
        decoded = wire.msgpack.unpackb(wire.msgpack.packb(message, use_bin_type=True))
        errors = [e.message for e in validator.iter_errors(decoded)]
        assert not errors, (message["type"], errors)
    plan = schema["$defs"]["observation"]["properties"]
    assert set(plan) == set(wire.OBS_ARRAYS) | {"neighbor_ids", "time", "config"}
    back = wire.observation_from(wire.msgpack.unpackb(wire.msgpack.packb(wire.observation_message(obs))))
    assert all(np.array_equal(getattr(back, k), getattr(obs, k)) for k in wire.OBS_ARRAYS)
