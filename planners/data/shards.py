"""Compressed sample shards on disk with a manifest that records the recipe."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from networks.errors import UserError

MANIFEST = "manifest.json"


def write_shard(path: Path, samples: dict[str, np.ndarray]) -> int:
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, **samples)
    os.replace(tmp, path)
    return len(next(iter(samples.values()))) if samples else 0


def write_manifest(root: Path, manifest: dict) -> None:
    tmp = root / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=2))
    os.replace(tmp, root / MANIFEST)


def read_manifest(root: str | Path) -> dict:
    path = Path(root) / MANIFEST
    if not path.is_file():
        raise UserError(f"{root} is not a data directory (no {MANIFEST}); make one with `sumo-bridge collect`")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise UserError(f"{path} is not valid JSON: {err}")


def load_shards(root: str | Path, names: list[str] | None = None) -> dict[str, np.ndarray]:
    """All samples of the listed shards (default: every shard in the manifest), concatenated."""
    manifest = read_manifest(root)
    names = names if names is not None else [s["file"] for s in manifest["shards"] if s["samples"]]
    if not names:
        raise UserError(f"{root} holds no samples")
    parts: dict[str, list] = {}
    for name in names:
        path = Path(root) / name
        try:
            with np.load(path) as z:
                for k in z.files:
                    parts.setdefault(k, []).append(z[k])
        except (OSError, ValueError) as err:
            raise UserError(f"cannot read shard {path}: {err}")
    return {k: np.concatenate(v) for k, v in parts.items()}
