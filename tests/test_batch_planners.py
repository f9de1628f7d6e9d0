"""Planners that fail a whole run (not one plan call), for the batch tests' failure capture.

Loaded by worker processes as tests.test_batch_planners:Class; holds no tests itself.
"""
from __future__ import annotations

import time

from planners.idm import IDMPlanner


class CrashOnInit(IDMPlanner):
    """A planner that cannot even be built (a bad checkpoint, say)."""

    def __init__(self):
        raise RuntimeError("weights missing")


class CrashOnReset(IDMPlanner):
    def reset(self, context):
        raise ValueError("reset exploded")


class Hangs(IDMPlanner):
    """Never gets ready: its constructor, which no plan budget bounds, sleeps; the per-run timeout must stop it."""

    def __init__(self):
        time.sleep(3600)
