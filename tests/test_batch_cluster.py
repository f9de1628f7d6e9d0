"""The Ray engine on a real multi-node cluster, and what a driver killed with SIGKILL leaves (real Ray, real SUMO).

A worker node that cannot read the driver's files: every input of the grid (a network given as a .sumocfg with
its net and route files, a `diffusion-dit@FILE` ego, a [guidance] file, a stress scene file with its own
adversary `weights`) lies in a directory that is removed once the batch is planned and before the cluster
has a node that can run anything; the node has its own cache and temporary directory. The batch completes
with the local engine's results, each file put in the node's cache under its sha256. kill -9 of a driver: on
the cluster Ray ends its job's workers; on a local instance the engine's guard removes every process Ray started.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from networks.digests import content_sha256
from networks.presets import resolve_network
from planners.diffusion.planner import shipped_weights
from planners.guidance.named import guidance_path
from scenarios.batch import BatchOptions, ResultStore, load_grid, run_batch
from scenarios.batch.inputs import INPUT, Shipped, ShippedFileError, inputs_root, materialise
from scenarios.batch.store import done_count
from tests.processes import alive, assert_all_gone, default_signals, descendants, marked, marked_env

pytestmark = pytest.mark.slow  # SUMO scenes, diffusion sampling or training: -m 'not slow' skips them
ray = pytest.importorskip("ray")

ROOT = Path(__file__).resolve().parents[1]

SCENE = """
name = "adv-from-file"
[scene]
network = "highway-3lane"
warmup = 15.0
[adversary]
rule = "lead_brake"
max_gap = 150.0
weights = "adversary.pt"
[guidance]
sampler = "dps"
[[guidance.energy]]
type = "braking"
"""


def _inputs(d: Path) -> None:
    """Every kind of input file a job reads by path, in `d`."""
    d.mkdir()
    shutil.copyfile(resolve_network("highway-3lane"), d / "road.net.xml")
    (d / "demand.rou.xml").write_text('<routes>\n  <flow id="bg" begin="0" end="60" vehsPerHour="900" from="main.0" '
                                      'to="main.2" departLane="random" departSpeed="max"/>\n</routes>\n')
    (d / "run.sumocfg").write_text('<configuration><input><net-file value="road.net.xml"/>'
                                   '<route-files value="demand.rou.xml"/></input></configuration>\n')
    shutil.copyfile(shipped_weights("dit"), d / "ego.pt")
    (d / "adversary.pt").write_bytes(shipped_weights("dit").read_bytes() + b"\n")  # another file, the same model
    shutil.copyfile(guidance_path("keep-lane"), d / "lane.toml")
    (d / "scene.toml").write_text(SCENE)


def _grid(tmp: Path) -> Path:
    inputs = tmp / "inputs"
    path = tmp / "grid.toml"
    path.write_text(f"""
name = "shipped"
[grid]
scenarios = ["nominal", "inputs/scene.toml"]
planners = ["diffusion-dit@{inputs / 'ego.pt'}"]
guidance = ["inputs/lane.toml"]
networks = ["inputs/run.sumocfg"]
routes = ["inputs/run.sumocfg"]
seeds = 1
duration = 0.5
""")
    return path


def _rows(out: Path) -> dict[str, dict]:
    with ResultStore(out) as store:
        return {r["config_hash"]: r for r in store.rows()}


def _comparable(summary: dict) -> dict:
    """A row's numbers without wall-clock timings."""
    out = {k: v for k, v in summary.items() if not k.startswith(("ms.", "sim_wall")) and k != "record"}
    record = summary.get("record")
    if record:
        out["record"] = {k: v for k, v in record.items() if k not in ("no_adv", "adv")}
        out["record"].update({m: {k: v for k, v in record[m].items() if k != "run"}
                              for m in ("no_adv", "adv") if m in record})
    return out


def _start(args: list[str], logs: Path, env: dict) -> subprocess.Popen:
    logs.mkdir(parents=True, exist_ok=True)
    with open(logs / "stdout", "w") as out, open(logs / "stderr", "w") as err:
        return subprocess.Popen([sys.executable, "-m", "sumo_bridge_cli.main", *args], cwd=ROOT, env=env,
                                start_new_session=True, preexec_fn=default_signals(), stdout=out, stderr=err)


def test_a_batch_runs_on_a_worker_node_that_has_none_of_its_files(tmp_path):
    from ray.cluster_utils import Cluster

    _inputs(tmp_path / "inputs")
    grid = _grid(tmp_path)
    local = run_batch(load_grid(grid), BatchOptions(out=tmp_path / "local", workers=2, quiet=True))
    assert (local.done, local.failed) == (2, 0)
    expected = _rows(tmp_path / "local")
    assert {r["status"] for r in expected.values()} == {"done"}  # the stress job has its adversary

    node_cache, node_tmp, out = tmp_path / "node-cache", tmp_path / "node-tmp", tmp_path / "ray"
    node_tmp.mkdir()
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0, "include_dashboard": False})
    try:  # the head runs nothing: every task waits for the worker node, started once the inputs are gone
        env = {**marked_env(tmp_path.name), "SUMO_BRIDGE_CACHE": str(tmp_path / "driver-cache")}
        proc = _start(["batch", str(grid), "-o", str(out), "--engine", "ray", "--address", cluster.address,
                       "--workers", "2", "--quiet"], tmp_path / "logs", env)
        deadline = time.monotonic() + 60
        while not (out / "results.sqlite").exists():  # planned, every input shipped, the store opened
            assert proc.poll() is None and time.monotonic() < deadline, (tmp_path / "logs" / "stderr").read_text()
            time.sleep(0.05)
        shutil.rmtree(tmp_path / "inputs")
        cluster.add_node(num_cpus=2, env_vars={"SUMO_BRIDGE_CACHE": str(node_cache), "TMPDIR": str(node_tmp)})
        proc.wait(timeout=120)
        assert proc.returncode == 0, (tmp_path / "logs" / "stderr").read_text()
        shipped = {p.name: p for p in (node_cache / "batch-inputs").rglob("*") if p.is_file()}
        assert not list(node_tmp.glob("sumo-bridge-*"))  # each run's directory in the node's temporary one, removed
        _kill_a_driver_on_the_cluster(cluster.address, tmp_path)
    finally:
        cluster.shutdown()
    got = _rows(out)
    assert set(got) == set(expected)
    for h, row in expected.items():
        assert got[h]["status"] == row["status"]
        assert _comparable(got[h]["summary"]) == _comparable(row["summary"])
    # what the node ran on: each shipped file in its own cache, under its sha256, the same bytes
    assert set(shipped) == {"road.net.xml", "demand.rou.xml", "ego.pt", "adversary.pt", "lane.toml"}
    driver = {p.name: p for p in (tmp_path / "driver-cache" / "batch-inputs").rglob("*") if p.is_file()}
    for name, p in shipped.items():
        assert p.parent.name == content_sha256(p)[:16] and p.read_bytes() == driver[name].read_bytes()
    result = json.loads(next((out / "runs").rglob("adv/result.json")).read_text())
    assert result["config"]["planner"] == f"diffusion-dit@{tmp_path / 'inputs' / 'ego.pt'}"  # the user's name
    assert result["stress"]["scenario"]["adversary"]["weights"].startswith(str(node_cache))


def _ray_workers(prefix: bytes = b"ray::") -> set[int]:
    """The Ray worker processes below this one (the cluster's nodes are its children), not the node agents."""
    out = set()
    for pid in descendants(os.getpid()):
        try:
            name = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0]
        except OSError:
            continue
        if name.startswith(prefix) and not name.endswith(b"Agent") and alive(pid):
            out.add(pid)
    return out


def _kill_a_driver_on_the_cluster(address: str, tmp: Path) -> None:
    """kill -9 of a driver running a batch on a cluster: Ray ends its job, and with it the job's workers."""
    grid = tmp / "kill.toml"
    grid.write_text(GRID)
    out = tmp / "killed"
    proc = _start(["batch", str(grid), "-o", str(out), "--engine", "ray", "--address", address, "--workers", "2",
                   "--quiet"], tmp / "kill-logs", marked_env(tmp.name))
    deadline = time.monotonic() + 60
    while not _ray_workers(b"ray::run_remote"):  # a task of its job is running
        assert proc.poll() is None and time.monotonic() < deadline, (tmp / "kill-logs" / "stderr").read_text()
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 10
    while _ray_workers() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _ray_workers()


def test_a_shipped_file_whose_bytes_do_not_match_is_one_line(tmp_path, monkeypatch):
    monkeypatch.setenv("SUMO_BRIDGE_CACHE", str(tmp_path))
    f = Shipped("0" * 64, "weights.pt")
    with pytest.raises(ShippedFileError) as err:
        materialise(f, b"not those bytes")
    assert "\n" not in str(err.value) and "weights.pt" in str(err.value) and "sha256" in str(err.value)
    assert not list(inputs_root().rglob("*.pt*"))  # nothing half-written stays
    good = Shipped(content_sha256(shipped_weights("ssds")), "ssds.pt")
    assert materialise(good, shipped_weights("ssds").read_bytes()).read_bytes() == shipped_weights("ssds").read_bytes()
    good.path().write_bytes(b"changed on the node")  # a copy changed after it was placed is not used
    with pytest.raises(ShippedFileError, match="was not sent, or its copy"):
        materialise(good)
    from scenarios.batch.ray_engine import run_remote
    from scenarios.batch.task import RunTask
    from scenarios.batch.inputs import JobInputs

    task = RunTask("h" * 64, "nominal", "idm", {}, {"model": "idm", "overrides": {}}, JobInputs((f,)), 10.0)
    rec = run_remote(task, None, b"not those bytes")  # the Ray task body, as a node runs it
    assert (rec.status, rec.error_kind) == ("failed", INPUT) and "\n" not in rec.error


GRID = """
name = "killed"
[grid]
scenarios = ["nominal"]
seeds = 2
duration = 1
"""


def _stored(out: Path) -> list[tuple]:
    return [(h, r["status"]) for h, r in _rows(out).items()]


def test_kill_9_of_a_driver_on_a_local_ray_instance_leaves_no_process_and_a_resume_runs_each_job_once(tmp_path):
    """Ray ties its GCS and raylet to the driver that started them, but its agents outlived a killed driver:
    the engine's guard removes every process the instance started."""
    grid = tmp_path / "grid.toml"
    grid.write_text(GRID)
    out = tmp_path / "out"
    cmd = ["batch", str(grid), "-o", str(out), "--engine", "ray", "--workers", "1", "--quiet"]
    mark = f"{tmp_path.name}-kill"
    proc = _start(cmd, tmp_path / "first", marked_env(mark))
    deadline = time.monotonic() + 90
    while done_count(out) < 1:
        assert proc.poll() is None and time.monotonic() < deadline, (tmp_path / "first" / "stderr").read_text()
        time.sleep(0.05)
    assert len(marked(mark)) > 3  # the driver, the guard, Ray's GCS, raylet, agents and a worker
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert_all_gone(marked(mark), within_s=10.0)
    first = _stored(out)
    assert len(first) == 1

    proc = _start(cmd, tmp_path / "again", marked_env(mark))
    proc.wait(timeout=120)
    assert proc.returncode == 0, (tmp_path / "again" / "stderr").read_text()
    assert_all_gone(marked(mark), within_s=0.0)  # a finished batch leaves nothing behind either
    final = _stored(out)
    assert len(final) == 2 and {s for _, s in final} == {"done"} and set(first) <= set(final)
