"""The road of a scenario: a SUMO net written as OpenDRIVE, an OpenDRIVE file imported back, and the frame.

Frame: netconvert writes a .net.xml's OpenDRIVE in the net's own cartesian frame (its offset
normalisation is off for a net input), so road.xodr's inertial frame *is* the SUMO net's frame, which is the
frame of every run log; the net's netOffset (local = projected original + netOffset) is recorded in the
xosc. Importing the .xodr back (networks.imports) normalises again: the imported net's local frame is
the OpenDRIVE frame shifted by that net's own netOffset, so xosc positions map to it by adding it.
"""
from __future__ import annotations

import re
from pathlib import Path

from networks.errors import UserError
from networks.files import reading
from networks.imports import convert_import
from networks.sumo_tools import SumoToolError, run_tool

_LOCATION = re.compile(rb"<location\b[^>]*>")
_OFFSET = re.compile(rb'netOffset="([^"]+)"')


def net_offset(net: str | Path) -> tuple[float, float]:
    """The netOffset of a .net.xml's <location> ((0, 0) when it has none): local = original + offset."""
    with reading(net, "network file", "re-run to rebuild it"), open(net, "rb") as fh:
        head = fh.read(1 << 16)
    loc = _LOCATION.search(head)
    m = _OFFSET.search(loc.group(0)) if loc else None
    if m is None:
        return 0.0, 0.0
    x, y = (float(v) for v in m.group(1).split(b",")[:2])
    return x, y


def write_xodr(net: str | Path, out: str | Path) -> Path:
    """netconvert's OpenDRIVE (1.4) output of a SUMO net; a failure is one UserError line."""
    out = Path(out)
    try:
        run_tool("netconvert", ["--sumo-net-file", str(net), "--opendrive-output", str(out), "--no-warnings"])
    except SumoToolError as err:
        last = str(err).strip().splitlines()[-1]
        raise UserError(f"netconvert could not write OpenDRIVE for {net}: {last}") from None
    return out


def import_xodr(xodr: str | Path) -> tuple[Path, tuple[float, float]]:
    """The cached SUMO net of an OpenDRIVE file and that net's netOffset (xodr frame + offset = net frame)."""
    net = convert_import(xodr, "xodr")
    return net, net_offset(net)
