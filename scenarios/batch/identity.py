"""A run's identity: the sha256 of its full configuration in canonical JSON.

Canonical means sorted keys, no whitespace, floats as Python writes them; `4` and `4.0` are the
same duration because the scenario kind normalises numbers before the configuration is built.
"""
from __future__ import annotations

import functools
import hashlib
import json
from pathlib import Path


def canonical(config: dict) -> str:
    return json.dumps(config, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)


def config_hash(config: dict) -> str:
    return hashlib.sha256(canonical(config).encode()).hexdigest()


def file_sha256(path: str | Path) -> str:
    """sha256 of a file's content (weights): hashed once per process for each size and modification time."""
    p = Path(path)
    st = p.stat()
    return _sha256(str(p.resolve()), st.st_size, st.st_mtime_ns)


@functools.lru_cache(maxsize=64)
def _sha256(path: str, size: int, mtime_ns: int) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
