"""Stress scenario files: the shipped library loads, and every kind of mistake is a one-line UserError."""
from __future__ import annotations

import dataclasses
import json

import pytest

from networks.errors import UserError
from scenarios.scene_config import SceneConfig
from scenarios.stress.spec import (
    DEFAULT_SET, RULES, SCENE_KEYS, AdversaryRule, StressScenario, library_names, load_scenario,
    resolve_scenarios,
)

GOOD = '''
name = "my-cut-in"
description = "test"
background = "reactive"
[scene]
network = "highway-3lane"
traffic_model = "idm"
duration = 15.0
density = 14.0
ego_start = 300.0
ego_lane = 1
[adversary]
rule = "cut_in"
ahead = 40.0
behind = 15.0
[guidance]
sampler = "dps"
[[guidance.energy]]
type = "lane_change"
trigger_distance = 30.0
[[guidance.energy]]
type = "ttc"
lead = 10
'''


def write(tmp_path, text: str, name: str = "case.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def edit(old: str, new: str) -> str:
    assert old in GOOD
    return GOOD.replace(old, new, 1)


def test_library_has_every_kind_and_road():
    names = library_names()
    for prefix in ("cut-in", "lead-brake", "combined"):
        for road in ("straight", "curved", "onramp"):
            assert f"{prefix}-{road}" in names
    assert {"intersection-grid", "intersection-nuplan", "combined-straight-replay"} <= set(names)
    assert set(DEFAULT_SET) <= set(names)


@pytest.mark.parametrize("name", library_names())
def test_every_library_file_loads(name):
    s = load_scenario(name)
    assert s.name == name and s.kind == s.adversary.rule and s.kind in RULES
    assert s.kind.replace("_", "-") in name
    assert s.background == ("replay" if name.endswith("-replay") else "reactive")
    assert s.scene.duration == 15.0 and 8.0 <= s.scene.density <= 18.0
    assert s.guidance["sampler"] == "dps"
    for entry in s.guidance["energy"]:
        assert entry.get("agent", 1) == 1 and entry.get("rows", [1]) == [1]
    a, b = s.guidance_spec(), s.guidance_spec()
    assert a.sampler == "dps" and a.energy is not None and a.energy is not b.energy  # fresh trigger state
    assert a.energy.rows == (1,)
    json.dumps(s.to_dict())


def test_library_networks_and_energies_per_kind():
    nets = {n: load_scenario(n).scene.network for n in library_names()}
    assert nets["cut-in-curved"] == "highway-curved" and nets["lead-brake-onramp"] == "highway-onramp"
    assert nets["intersection-grid"] == "urban-grid" and nets["intersection-nuplan"] == "nuplan-intersection"
    types = {n: [e["type"] for e in load_scenario(n).guidance["energy"]] for n in DEFAULT_SET}
    assert types["cut-in-straight"] == ["lane_change"]
    assert types["lead-brake-straight"] == ["braking"]
    assert types["combined-straight"] == ["combined", "collision"]  # the adversary keeps clear of bystanders
    combined = load_scenario("combined-straight").guidance["energy"]
    assert combined[0]["hold"] is True and combined[1]["agent"] == 1
    assert types["intersection-grid"] == ["crossing", "own_lane", "collision"]  # timed along its own lane
    brake = load_scenario("lead-brake-straight")
    assert brake.guidance["energy"][0]["plan_dt"] == pytest.approx(brake.adversary.replan_every * 0.1)


def test_scene_keys_cover_nominal_scenario():
    assert set(SCENE_KEYS) == {f.name for f in dataclasses.fields(SceneConfig)}


# scene keys and job / scene hashes as the code before the fields added later (routes, route,
# ego_before_merge, ego_green_after) gave them: a scene that does not set those keeps its stored rows and
# rollouts; intersection-nuplan sets route and ego_green_after since commit 6b57a50 (before: 3db1ca716a51aa90)
PINNED_SCENE_KEYS = {"combined-curved": "bc741ed36d0d73f0", "combined-onramp": "6e306a47a0a77585",
                     "combined-straight": "4774ccd3df783186", "cut-in-onramp": "6e306a47a0a77585",
                     "intersection-grid": "7654343bcb031cbd", "intersection-nuplan": "2d07f55b81951e8e",
                     "lead-brake-curved": "94529a7819577a7d", "lead-brake-onramp": "faf08a4cd1a8c7fa",
                     "lead-brake-straight": "364f1c8575ab2ffb"}
# a stress job's hash covers its adversary's weights: re-pinned for dit-v3 (before:
# da2854c63bbd6ff1, d0a41c48909db72a), and again for the adversary's lane_bound field (1ddc2f72e496070e,
# 7ae1a4a121af1716), and for dit-v4 (c56f5da046e24310, 2af10aa60b57ddd6); the scene
# hashes and the nominal job's did not move
PINNED_JOBS = {("nominal", 1): ("89572640a4e383fb", "d8314c4bb76d56e0"),
               ("cut-in-onramp", 0): ("dc3b28ab45acccfc", "ea99fb9fd86afd89"),
               ("combined-straight", 1): ("51ff640bfe0ef414", "2506d6aa066864d2")}


def test_scene_keys_and_job_hashes_are_pinned(tmp_path):
    from pathlib import Path

    from scenarios.batch import parse_grid
    from scenarios.batch.identity import config_hash
    from scenarios.batch.netspec import PreparedNetwork

    assert {n: load_scenario(n).scene.key() for n in PINNED_SCENE_KEYS} == PINNED_SCENE_KEYS
    assert SceneConfig().key() == "3e20f8e8cecf3026"
    grid = parse_grid({"grid": {"scenarios": ["nominal", "cut-in-onramp", "combined-straight"], "planners": ["idm"],
                                "seeds": 2}}, tmp_path / "g.toml")
    got = {}
    for r in grid.runs:  # a fixed network digest: the pin is of the configuration, not of netconvert's output
        net = PreparedNetwork(r.network, Path("n.net.xml"), "0" * 64)
        got[(r.scenario, r.params["seed"])] = (config_hash(r.config(net))[:16], config_hash(r.scene_config(net))[:16])
    assert {k: got[k] for k in PINNED_JOBS} == PINNED_JOBS
    assert SceneConfig(route=["a"]).key() != SceneConfig().key()  # a scene that sets one is another scene


def test_load_from_path_and_defaults(tmp_path):
    s = load_scenario(write(tmp_path, edit('name = "my-cut-in"\n', "")))
    assert s.name == "case" and s.source.endswith("case.toml")
    assert s.scene.ego_start == 300.0 and s.scene.lane_change == "lc2013"
    assert s.adversary == AdversaryRule("cut_in") and s.guidance["energy"][1]["agent"] == 1
    assert isinstance(s, StressScenario)


def test_resolve_names_kinds_globs_and_default():
    assert [s.name for s in resolve_scenarios(None)] == list(DEFAULT_SET)
    assert [s.name for s in resolve_scenarios("cut-in-straight, lead-brake-curved")] == \
        ["cut-in-straight", "lead-brake-curved"]
    assert [s.name for s in resolve_scenarios(["cut-in-straight", "cut-in-straight"])] == ["cut-in-straight"]
    kind = resolve_scenarios("cut_in")
    assert {s.name for s in kind} == {"cut-in-straight", "cut-in-curved", "cut-in-onramp"}
    assert {s.name for s in resolve_scenarios("combined")} == \
        {"combined-straight", "combined-curved", "combined-onramp", "combined-straight-replay"}
    assert {s.name for s in resolve_scenarios("intersection-*")} == {"intersection-grid", "intersection-nuplan"}
    assert len(resolve_scenarios("*")) == len(library_names())


def test_resolve_paths_and_unknowns(tmp_path):
    path = write(tmp_path, GOOD)
    assert [s.name for s in resolve_scenarios(f"{path},cut-in-straight")] == ["my-cut-in", "cut-in-straight"]
    with pytest.raises(UserError, match="cut-in-straight"):  # lists what exists
        resolve_scenarios("cut-in-nowhere")
    with pytest.raises(UserError, match="match nothing"):
        resolve_scenarios("nothing-*")
    with pytest.raises(UserError, match="not found"):
        resolve_scenarios(str(tmp_path / "missing.toml"))
    with pytest.raises(UserError, match="none given"):
        resolve_scenarios(" , ")


@pytest.mark.parametrize("text, key", [
    (GOOD + "colour = 'red'\n", "colour"),  # top level (after the last table it lands in the energy)
    ("colour = 'red'\n" + GOOD, "colour"),
    (edit("ego_lane = 1\n", "ego_lane = 1\nego_lanes = 2\n"), "ego_lanes"),
    (edit("behind = 15.0\n", "behind = 15.0\nbehnd = 3.0\n"), "behnd"),
    (edit('sampler = "dps"\n', 'sampler = "dps"\nsteps = 3\n'), "steps"),
    (edit("lead = 10\n", "lead = 10\nleed = 3\n"), "leed"),
    (edit('sampler = "dps"\n', 'sampler = "dps"\n[guidance.dps]\nlrr = 0.1\n'), "lrr"),
])
def test_unknown_keys_are_named(tmp_path, text, key):
    with pytest.raises(UserError, match=key) as err:
        load_scenario(write(tmp_path, text))
    assert "case.toml" in str(err.value) and "\n" not in str(err.value)


def test_unknown_top_level_key_lists_valid_ones(tmp_path):
    with pytest.raises(UserError, match="valid: name, description, background, scene, adversary, guidance"):
        load_scenario(write(tmp_path, "colour = 'red'\n" + GOOD))
    with pytest.raises(UserError, match=r"\[scene\].*valid: network"):
        load_scenario(write(tmp_path, edit("ego_lane = 1\n", "lanes = 1\n")))


@pytest.mark.parametrize("old, new, match", [
    ("duration = 15.0", "duration = -1.0", "duration"),
    ("duration = 15.0", "duration = 0", "duration"),
    ("duration = 15.0", 'duration = "long"', "duration"),
    ("density = 14.0", "density = -3.0", "density"),
    ('rule = "cut_in"', 'rule = "ram"', "ram"),
    ("ahead = 40.0", "ahead = -1.0", "ahead"),
    ("ahead = 40.0", "room = -1.0", "room"),
    ("ahead = 40.0", "min_gap = 70.0", "min_gap"),
    ("ahead = 40.0", "replan_every = 0", "replan_every"),
    ("ahead = 40.0", "replan_every = 1.5", "replan_every"),
    ("ahead = 40.0", 'decoder = "gpt"', "decoder"),
    ("ahead = 40.0", 'weights = "nowhere.pt"', "weights"),
    ("ahead = 40.0", 'lane_bound = "yes"', "lane_bound = 'yes' must be true or false"),
    ("ahead = 40.0", "lane_bound = 1", "lane_bound"),
    ('background = "reactive"', 'background = "frozen"', "frozen"),
    ('traffic_model = "idm"', 'traffic_model = "warp"', "warp"),
    ('network = "highway-3lane"', 'network = "highway-9lane"', "highway-9lane"),
    ('network = "highway-3lane"', 'network = "missing.net.xml"', "not found"),
    ('network = "highway-3lane"', 'network = "missing.gpkg@1,2,3"', "not found"),
    ('network = "highway-3lane"', 'network = "missing.gpkg@1,2"', "MAP.gpkg"),
    ("ego_lane = 1", "ego_lane = -1", "ego_lane"),
    ("ego_lane = 1", "ego_lane = 1\nego_green_after = -2.0", "ego_green_after"),
    ("ego_lane = 1", 'ego_lane = 1\nego_green_after = "soon"', "ego_green_after"),
    ("ego_lane = 1", "ego_lane = 1\nego_green_after = 4.0", "no traffic light on the ego's route"),
    ("lead = 10", "lead = 10\nagent = 3", "agent = 3"),
    ("lead = 10", "lead = 10\nagent = 0", "row 1"),
    ('type = "ttc"', 'type = "warp_drive"', "warp_drive"),
    ('type = "ttc"', 'type = "collision"', "collision"),
    ('sampler = "dps"', 'sampler = "magic"', "magic"),
    ('sampler = "dps"', 'sampler = "dps"\nrows = [0, 1]', "rows"),
    ('[adversary]\nrule = "cut_in"', '[adversary]\nrule = "lead_brake"', None),  # valid: control case
    ('trigger_distance = 30.0', 'trigger_distance = "far"', "trigger_distance"),
])
def test_bad_values(tmp_path, old, new, match):
    path = write(tmp_path, edit(old, new))
    if match is None:
        assert load_scenario(path).kind == "lead_brake"
        return
    with pytest.raises(UserError, match=match) as err:
        load_scenario(path)
    assert "\n" not in str(err.value)


def test_braking_plan_dt_follows_replan_rate(tmp_path):
    brake = edit('type = "lane_change"\ntrigger_distance = 30.0', 'type = "braking"\ndecel = 4.0')
    s = load_scenario(write(tmp_path, brake.replace("ahead = 40.0", "replan_every = 3")))
    assert s.guidance["energy"][0]["plan_dt"] == pytest.approx(0.3)
    with pytest.raises(UserError, match="plan_dt"):
        load_scenario(write(tmp_path, brake.replace("decel = 4.0", "decel = 4.0\nplan_dt = 0.1")))
    combined = edit('type = "lane_change"\ntrigger_distance = 30.0', 'type = "combined"')
    assert load_scenario(write(tmp_path, combined)).guidance["energy"][0]["plan_dt"] == pytest.approx(0.2)
    with pytest.raises(UserError, match="plan_dt"):
        load_scenario(write(tmp_path, combined.replace('type = "combined"', 'type = "combined"\nplan_dt = 0.1')))


def test_bad_toml_and_missing_tables(tmp_path):
    with pytest.raises(UserError, match="not valid TOML"):
        load_scenario(write(tmp_path, GOOD + "\n[scene\n"))
    with pytest.raises(UserError, match=r"\[guidance\]"):
        load_scenario(write(tmp_path, GOOD.split("[guidance]")[0]))
    with pytest.raises(UserError, match=r"\[adversary\]"):
        load_scenario(write(tmp_path, GOOD.replace('[adversary]\nrule = "cut_in"\nahead = 40.0\nbehind = 15.0\n', "")))
    with pytest.raises(UserError, match="rule"):
        load_scenario(write(tmp_path, GOOD.replace('rule = "cut_in"\n', "")))


def test_relative_net_path_resolves_beside_the_file(tmp_path):
    import shutil

    from networks.presets import resolve_network

    shutil.copy(resolve_network("highway-3lane"), tmp_path / "road.net.xml")  # a user file is checked against it
    s = load_scenario(write(tmp_path, edit('network = "highway-3lane"', 'network = "road.net.xml"')))
    assert s.scene.network == str((tmp_path / "road.net.xml").resolve())


def test_with_seed_changes_only_the_seed():
    s = load_scenario("combined-straight")
    t = s.with_seed(7)
    assert t.scene.seed == 7 and s.scene.seed == 0
    a, b = s.to_dict(), t.to_dict()
    a["scene"].pop("seed"), b["scene"].pop("seed")
    assert a == b
    assert t.guidance_spec().energy is not s.guidance_spec().energy


def test_nuplan_intersection_preset_has_junction_lanes():
    from networks.lanemap import LaneMap
    from networks.presets import PRESETS, resolve_network

    assert "nuplan-intersection" in PRESETS
    net = resolve_network("nuplan-intersection")
    assert net.name.endswith(".net.xml") and net.is_file()  # in the cache (other test modules may move it)
    lm = LaneMap.from_net(net)
    assert lm.is_internal.any() and (~lm.is_internal).sum() >= 8
    assert resolve_network("nuplan-intersection") == net  # cached
