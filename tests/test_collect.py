"""`sumo-bridge collect` on real SUMO: shards, manifest, determinism per seed, sample layout."""
from __future__ import annotations

import numpy as np
import pytest

from planners.data.collect import collect
from planners.data.recipe import Recipe
from planners.data.shards import load_shards, read_manifest

pytestmark = pytest.mark.slow  # SUMO scenes, diffusion sampling or training: -m 'not slow' skips them

TINY = dict(sims=2, record_s=12.0, warmup_s=4.0, egos_per_time=3, urban_share=0.0)


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    collect(Recipe(**TINY), root, workers=2, progress=False)
    return root


def test_manifest_and_layout(tiny_data):
    m = read_manifest(tiny_data)
    assert m["samples"] > 0 and len(m["shards"]) == 2 and m["recipe"]["sims"] == 2
    assert m["samples_per_s_per_core"] > 0
    d = load_shards(tiny_data)
    n = len(d["future"])
    cfg = Recipe().observation
    assert d["neighbor_agents_past"].shape == (n, cfg.num_neighbors, 21, 11)
    assert d["lanes"].shape == (n, cfg.num_lanes, cfg.lane_points, 12)
    assert d["future"].shape == (n, 11, 80, 4) and d["future_mask"][:, 0].all()
    # the ego starts at the origin of its own frame, heading along x, and moves forward
    np.testing.assert_allclose(d["current"][:, 0], np.tile([0.0, 0.0, 1.0, 0.0], (n, 1)), atol=1e-5)
    assert (d["future"][:, 0, -1, 0] > 0).mean() > 0.95
    # predicted neighbours are the observation's nearest ones: the same current positions
    ok = d["agent_mask"][:, 1]
    np.testing.assert_allclose(d["current"][ok, 1, :2], d["neighbor_agents_past"][ok, 0, -1, :2], atol=1e-4)


def test_deterministic_per_seed(tiny_data, tmp_path):
    collect(Recipe(**TINY), tmp_path, workers=1, progress=False)
    a, b = load_shards(tiny_data), load_shards(tmp_path)
    for k in ("future", "lanes", "neighbor_agents_past"):
        np.testing.assert_array_equal(a[k], b[k])


def test_an_interrupted_collect_resumes_without_redoing_its_shards(tiny_data, tmp_path):
    """As if Ctrl-C came after the first shard: the progress file keeps it, the next collect only adds the rest."""
    import json
    import shutil

    from planners.data.collect import PARTIAL

    first = read_manifest(tiny_data)["shards"][0]
    shutil.copy(tiny_data / first["file"], tmp_path / first["file"])
    recipe = Recipe(**TINY)
    (tmp_path / PARTIAL).write_text(json.dumps({"recipe_key": recipe.key(), "shards": [first]}))
    stamp = (tmp_path / first["file"]).stat().st_mtime_ns
    m = collect(recipe, tmp_path, workers=1, progress=False)
    assert (tmp_path / first["file"]).stat().st_mtime_ns == stamp  # kept, not recorded again
    assert not (tmp_path / PARTIAL).exists() and len(m["shards"]) == 2
    assert m["samples"] == read_manifest(tiny_data)["samples"]
    np.testing.assert_array_equal(load_shards(tmp_path)["future"], load_shards(tiny_data)["future"])


def test_the_nuplan_share_draws_that_share_of_urban_networks_and_keeps_older_recipe_keys():
    # the shipped weights' junction data (planners/weights/*.md): its key must not move with the new field
    assert Recipe(sims=128, seed=1, urban_share=0.5, urban="mixed").key() == "358bf3e462ff"
    assert Recipe(urban="grid", nuplan_share=0.9).key() == Recipe().key()  # a grid recipe draws no nuPlan map

    def nuplan(share: float) -> float:
        specs = Recipe(sims=400, urban_share=1.0, urban="mixed", nuplan_share=share).sim_specs()
        return sum(s.network.get("preset") == "nuplan-intersection" for s in specs) / len(specs)

    assert nuplan(0.0) == 0.0 and nuplan(1.0) == 1.0
    assert abs(nuplan(0.25) - 0.25) < 0.06 and abs(nuplan(0.6) - 0.6) < 0.06
    assert Recipe(urban="mixed", nuplan_share=0.6).key() != Recipe(urban="mixed").key()
    with pytest.raises(ValueError, match="nuplan_share"):
        Recipe(urban="mixed", nuplan_share=-0.1)
