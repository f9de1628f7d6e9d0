"""Content-addressed cache for generated networks.

Entries are keyed by a hash of (kind, generator version, SUMO version, parameters), so the same
parameters build once. Each entry is built in a private temp dir and renamed into place, which is
atomic: two processes racing on the same key both succeed and one result wins.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any

CACHE_ENV = "SUMO_BRIDGE_CACHE"


def cache_root() -> Path:
    """$SUMO_BRIDGE_CACHE if set, else the platform's user cache dir for sumo-bridge."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env).expanduser()
    import platformdirs  # noqa: PLC0415 - only needed without the override

    return Path(platformdirs.user_cache_dir("sumo-bridge"))


def sumo_version() -> str:
    """Version of the installed SUMO wheel: netconvert output may differ between versions."""
    for dist in ("eclipse-sumo", "sumo"):
        try:
            return metadata.version(dist)
        except metadata.PackageNotFoundError:
            continue
    return "unknown"


def cache_key(kind: str, params: dict[str, Any], version: int) -> str:
    """Stable short hash of what produces an entry."""
    blob = json.dumps(
        {"kind": kind, "version": version, "sumo": sumo_version(), "params": params},
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def entry_dir(kind: str, params: dict[str, Any], version: int) -> Path:
    """Where the entry for these parameters lives (whether or not it is built yet)."""
    return cache_root() / "networks" / f"{kind}-{cache_key(kind, params, version)}"


def cached_build(
    kind: str,
    params: dict[str, Any],
    version: int,
    filename: str,
    build: Callable[[Path], None],
) -> Path:
    """Return ``<entry>/<filename>``, calling ``build(tmp_dir)`` to write it only on a cache miss."""
    final = entry_dir(kind, params, version)
    target = final / filename
    if target.is_file():
        return target
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", dir=final.parent))
    try:
        build(tmp)
        if not (tmp / filename).is_file():
            raise RuntimeError(f"network builder for {kind} did not write {filename}")
        (tmp / "params.json").write_text(
            json.dumps({"kind": kind, "version": version, "sumo": sumo_version(), "params": params}, indent=2)
        )
        try:
            os.rename(tmp, final)
        except OSError:
            if not target.is_file():  # not a lost race: a real failure
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return target
