"""Portable scenarios: a run exported as ASAM OpenSCENARIO 1.2 + OpenDRIVE, and such files replayed.

`export.py` writes a run directory as DIR/scenario.xosc (with scenariogeneration) and DIR/road.xodr
(netconvert's OpenDRIVE output); `script.py` reads the supported subset of an .xosc back; `motion.py`
turns each scripted vehicle into a pose timeline (pure functions); `replay.py` runs a planner-driven ego
against those vehicles on the imported road. Frames: docs/scenarios.md.
"""
