"""Shared fixtures: a private network/expert cache per test session, so tests never touch the user's."""
from __future__ import annotations

import os

import pytest


@pytest.fixture(scope="session", autouse=True)
def private_cache(tmp_path_factory):
    path = tmp_path_factory.mktemp("sumo-bridge-cache")
    old = os.environ.get("SUMO_BRIDGE_CACHE")
    os.environ["SUMO_BRIDGE_CACHE"] = str(path)
    yield path
    if old is None:
        os.environ.pop("SUMO_BRIDGE_CACHE", None)
    else:
        os.environ["SUMO_BRIDGE_CACHE"] = old
