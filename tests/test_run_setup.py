"""One run set-up: the scene prepared once per job, caches keyed by content, a random stream per role."""
from __future__ import annotations

import re
import sys

import numpy as np
import pytest
import torch

import scenarios.scene
from networks.cache import cache_root
from networks.presets import resolve_network
from planners.diffusion.planner import DiffusionPlanner
from scenarios.scene_config import SceneConfig
from scenarios.rollout import ROLLOUT_VERSION, cached_expert_path, sumo_rollout
from scenarios.scene import prepare_scene
from scenarios.stress.runner import run_scene
from scenarios.stress.spec import load_scenario
from sumo_bridge.planner import ROLE_ADVERSARY, ROLE_EGO, PlannerContext, role_seed
from sumo_bridge.vehicle import VehicleParams


@pytest.fixture
def count_preparations(monkeypatch):
    """Counts prepare_scene calls wherever a module imported it by name."""
    calls = []
    original = scenarios.scene.prepare_scene

    def counting(*args, **kwargs):
        calls.append(args[0])
        return original(*args, **kwargs)

    for module in list(sys.modules.values()):
        if getattr(module, "prepare_scene", None) is original:
            monkeypatch.setattr(module, "prepare_scene", counting)
    return calls


@pytest.mark.slow
def test_a_stress_job_prepares_its_scene_once(tmp_path, count_preparations):
    scn = load_scenario("lead-brake-straight").with_duration(1.0)
    rollout = sumo_rollout(prepare_scene(scn.scene))  # the batch's scene task, before the job
    count_preparations.clear()
    record = run_scene(scn, "idm", tmp_path, rollout=rollout)
    assert "adv" in record and "no_adv" in record  # both runs ran
    assert len(count_preparations) == 1


def _copy_network(tmp_path):
    path = tmp_path / "road.net.xml"
    path.write_text(resolve_network("highway-3lane").read_text())
    return path


def test_the_scene_key_follows_the_network_content_not_its_name(tmp_path):
    path = _copy_network(tmp_path)
    scn = SceneConfig(network=str(path), duration=1.0)
    key = prepare_scene(scn).key()
    text = path.read_text()
    path.write_text(text.replace("<net ", "<!-- a comment changes nothing --><net ", 1))
    assert prepare_scene(scn).key() == key
    limits = re.findall(r'speed="([0-9.]+)"', text)
    assert limits
    path.write_text(text.replace(f'speed="{limits[0]}"', 'speed="20.00"'))
    assert prepare_scene(scn).key() != key  # same path, other road: another scene


@pytest.mark.slow
def test_the_single_run_expert_is_recomputed_when_the_network_file_changes(tmp_path):
    path = _copy_network(tmp_path)
    scn = SceneConfig(network=str(path), duration=3.0, density=0.0)
    first = prepare_scene(scn)
    fast = cached_expert_path(first)
    text = path.read_text()
    path.write_text(re.sub(r'speed="[0-9.]+"', 'speed="8.00"', text))  # every lane much slower
    second = prepare_scene(scn)
    slow = cached_expert_path(second)
    for scene in (first, second):
        assert (cache_root() / "experts" / f"{scene.key()}-v{ROLLOUT_VERSION}.npy").is_file()
    travelled = [float(np.linalg.norm(xy[-1] - xy[0])) for xy in (fast, slow)]
    assert travelled[1] < travelled[0] - 5.0  # the slower road's expert, not the stale fast one


def _context(seed: int) -> PlannerContext:
    net = resolve_network("highway-3lane")
    return PlannerContext(net_path=net, lanemap=None, route_edges=[], route_lanes=np.zeros(0, int), dt=0.1,
                          vehicle=VehicleParams(), seed=seed)


def test_each_role_draws_its_own_stream_and_streams_are_reproducible():
    run = _context(7)
    assert run.for_role(ROLE_EGO).seed == 7  # a run without an adversary keeps its results
    assert run.for_role(ROLE_ADVERSARY).seed == role_seed(7, ROLE_ADVERSARY) != 7
    assert role_seed(7, ROLE_ADVERSARY) == role_seed(7, ROLE_ADVERSARY)
    assert len({role_seed(s, ROLE_ADVERSARY) for s in range(50)} | set(range(50))) == 100
    with pytest.raises(ValueError):
        run.for_role(ROLE_EGO).for_role(ROLE_ADVERSARY)  # always from the run's context
    noise = {}
    for role in (ROLE_EGO, ROLE_ADVERSARY, ROLE_ADVERSARY):
        model = DiffusionPlanner(decoder="dit")  # the shipped weights, as in a DiT-vs-DiT stress run
        model.reset(run.for_role(role))
        draw = model.noise  # the fixed initial noise every plan of the run starts from
        if role in noise:
            assert torch.equal(draw, noise[role])  # the same run draws the same noise again
        noise[role] = draw
    assert not torch.allclose(noise[ROLE_EGO], noise[ROLE_ADVERSARY])


def test_a_network_string_is_classified_once_the_same_everywhere(tmp_path, monkeypatch):
    from networks.errors import UserError
    from networks.reference import IMPORT, NET, PRESET, NetworkRef
    from scenarios.batch.netspec import parse_networks
    from scenarios.stress.spec import check_network

    path = _copy_network(tmp_path)
    (tmp_path / "road.osm").write_text("<osm/>")
    monkeypatch.chdir(tmp_path)
    assert NetworkRef.parse("highway-3lane") == NetworkRef(PRESET, "highway-3lane")
    assert NetworkRef.parse("road.net.xml") == NetworkRef(NET, str(path.resolve()))  # made absolute, once
    assert NetworkRef.parse("road.osm").kind == IMPORT
    with pytest.raises(UserError, match="nuPlan map not found"):
        NetworkRef.parse("missing.gpkg@1,2,3")
    for text in ("highway-3lane", "road.net.xml"):  # the scene file, the grid and the CLI agree
        ref = NetworkRef.parse(text)
        assert check_network(text, tmp_path, "scene") == str(ref)
        (spec,) = parse_networks([text], tmp_path)
        assert spec.value == str(ref) and spec.resolve() == ref.resolve()
    for bad in ("highway-9lane", "road.txt", "missing.net.xml"):
        with pytest.raises(UserError) as err:
            NetworkRef.parse(bad)
        with pytest.raises(UserError) as in_scene:
            check_network(bad, tmp_path, "scene")
        assert str(in_scene.value) == f"scene: {err.value}"
