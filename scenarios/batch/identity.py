"""A run's identity: the sha256 of its full configuration in canonical JSON.

Canonical means sorted keys, no whitespace, floats as Python writes them; `4` and `4.0` are the
same duration because the scenario kind normalises numbers before the configuration is built.
"""
from __future__ import annotations

import hashlib
import json


def canonical(config: dict) -> str:
    return json.dumps(config, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)


def config_hash(config: dict) -> str:
    return hashlib.sha256(canonical(config).encode()).hexdigest()
