"""Example grid files for `sumo-bridge batch` (package data)."""
from __future__ import annotations

from importlib import resources
from pathlib import Path


def example_grid() -> Path:
    """Path of the shipped example grid (copy it to start your own)."""
    return Path(str(resources.files(__name__) / "example.toml"))
