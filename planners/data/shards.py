"""Compressed sample shards on disk with a manifest that records the recipe."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from networks.errors import UserError
from networks.files import NPZ_MAGIC, expect, expect_magic, load_json, one_line, reading

MANIFEST = "manifest.json"


def write_shard(path: Path, samples: dict[str, np.ndarray]) -> int:
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, **samples)
    os.replace(tmp, path)
    return len(next(iter(samples.values()))) if samples else 0


def write_manifest(root: Path, manifest: dict, name: str = MANIFEST) -> None:
    """Atomically: a reader sees the old file or the new one, never half of it."""
    tmp = root / (name + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=2))
    os.replace(tmp, root / name)


HINT = "collect the data again with `sumo-bridge collect`"
RECIPE_KEYS = ("observation", "predicted_neighbors", "future_frames", "past_frames")


def _manifest_problem(manifest: object) -> str | None:
    """What the readers of a manifest would trip over (None: nothing)."""
    if not isinstance(manifest, dict):
        return "is not a JSON object"
    shards, recipe = manifest.get("shards"), manifest.get("recipe")
    if not isinstance(shards, list) or not all(isinstance(s, dict) and isinstance(s.get("file"), str)
                                               and type(s.get("samples")) is int for s in shards):
        return "has no list of shards with file and samples"
    if not isinstance(recipe, dict) or any(k not in recipe for k in RECIPE_KEYS):
        return f"has no recipe with {', '.join(RECIPE_KEYS)}"
    if not isinstance(recipe["observation"], dict) or not isinstance(manifest.get("recipe_key"), str):
        return "has no recipe observation table or recipe_key"
    return None


def read_manifest(root: str | Path) -> dict:
    path = Path(root) / MANIFEST
    if not path.is_file():
        raise UserError(f"{root} is not a data directory (no {MANIFEST}); make one with `sumo-bridge collect`")
    manifest = load_json(path, "data manifest", HINT)
    problem = _manifest_problem(manifest)
    expect(problem is None, path, "data manifest", problem or "", HINT)
    return manifest


def _read_shard(path: Path) -> dict[str, np.ndarray]:
    """One shard's arrays: all sample keys, one length; anything else is a UserError naming the shard."""
    from .slicing import OBS_KEYS  # noqa: PLC0415

    expect_magic(path, NPZ_MAGIC, "data shard", "a NumPy .npz archive", HINT)
    with reading(path, "data shard", HINT):
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    missing = [k for k in (*OBS_KEYS, "current", "future", "future_mask", "agent_mask") if k not in arrays]
    expect(not missing, path, "data shard", f"lacks {', '.join(missing)}", HINT)
    lengths = {len(a) if a.ndim else -1 for a in arrays.values()}
    expect(len(lengths) == 1 and -1 not in lengths, path, "data shard", "holds arrays of different lengths", HINT)
    return arrays


def load_shards(root: str | Path, names: list[str] | None = None) -> dict[str, np.ndarray]:
    """All samples of the listed shards (default: every shard in the manifest), concatenated."""
    manifest = read_manifest(root)
    names = names if names is not None else [s["file"] for s in manifest["shards"] if s["samples"]]
    if not names:
        raise UserError(f"{root} holds no samples")
    shards = [_read_shard(Path(root) / name) for name in names]
    try:
        return {k: np.concatenate([sh[k] for sh in shards]) for k in shards[0]}
    except (KeyError, ValueError) as err:
        raise UserError(f"the shards of {Path(root) / MANIFEST} do not fit together "
                        f"({one_line(err)}); {HINT}") from None
