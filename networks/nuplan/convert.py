"""nuPlan map.gpkg -> SUMO .net.xml, with the id map and drivable area beside it.

Stages: read + project, validate, crop, plain XML, netconvert, record the projection in the net's
location element, index SUMO's connections (internal lanes, traffic-light link indices), export.
"""

from __future__ import annotations

import json
import re
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from networks.errors import UserError
from networks.nuplan.drivable import drivable_path, write_drivable
from networks.nuplan.idmap import IdMap, Link, idmap_path, stem
from networks.nuplan.model import NuplanMap, build_map
from networks.sumo_tools import run_tool

CONVERTER_VERSION = 1
NETCONVERT_OPTIONS = [
    "--offset.disable-normalization",  # SUMO coordinates = nuPlan's UTM metres
    "--no-turnarounds",
    "--geometry.remove", "false",
    "--junctions.corner-detail", "0",
    "--junctions.limit-turn-speed", "-1",  # connector speeds come from the map
    "--tls.default-type", "static",
    "--no-warnings",
]


@dataclass
class Conversion:
    """What a conversion wrote and what it skipped (lenient) or noted."""

    net: Path
    idmap: Path
    drivable: Path
    map: NuplanMap
    ids: IdMap
    skipped: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    report: dict | None = None


class _Stages:
    """A tqdm bar over the conversion stages (silent when quiet)."""

    def __init__(self, names: list[str], progress: bool) -> None:
        from tqdm import tqdm  # noqa: PLC0415

        self.bar = tqdm(total=len(names), desc="convert-nuplan", unit="stage", disable=not progress, leave=False)

    def next(self, name: str) -> None:
        self.bar.set_postfix_str(name)

    def done(self) -> None:
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def proj4(crs_text: str) -> str:
    """PROJ string SUMO can use for the net's projParameter."""
    import warnings  # noqa: PLC0415

    from pyproj import CRS  # noqa: PLC0415

    with warnings.catch_warnings():  # UTM zones lose nothing in a PROJ string
        warnings.simplefilter("ignore", UserWarning)
        return CRS.from_user_input(crs_text).to_proj4().replace("+type=crs", "").strip()


def _patch_location(net: Path, crs_text: str) -> None:
    """Record the map projection: projParameter (PROJ) and origBoundary in lon/lat."""
    from pyproj import CRS, Transformer  # noqa: PLC0415

    text = net.read_text()
    match = re.search(r"<location [^>]*/>", text)
    if match is None:
        return
    loc = match.group(0)
    conv = re.search(r'convBoundary="([^"]+)"', loc)
    x0, y0, x1, y1 = (float(v) for v in conv.group(1).split(",")) if conv else (0.0, 0.0, 0.0, 0.0)
    back = Transformer.from_crs(CRS.from_user_input(crs_text), CRS.from_user_input("EPSG:4326"), always_xy=True)
    lon, lat = back.transform([x0, x1], [y0, y1])
    new = (f'<location netOffset="0.00,0.00" convBoundary="{x0:.2f},{y0:.2f},{x1:.2f},{y1:.2f}" '
           f'origBoundary="{lon[0]:.7f},{lat[0]:.7f},{lon[1]:.7f},{lat[1]:.7f}" projParameter="{proj4(crs_text)}"/>')
    net.write_text(text[: match.start()] + new + text[match.end():])


def sumo_connections(net: Path) -> dict[tuple[str, str], tuple[str, str, int]]:
    """(from lane, to lane) -> (via, tl, linkIndex) for every connection between normal edges."""
    out = {}
    for _event, el in ET.iterparse(net):
        if el.tag == "connection":
            frm = el.get("from", "")
            if not frm.startswith(":"):
                key = (f"{frm}_{el.get('fromLane')}", f"{el.get('to')}_{el.get('toLane')}")
                out[key] = (el.get("via", ""), el.get("tl", ""), int(el.get("linkIndex", -1)))
        if el.tag in ("edge", "connection", "junction"):
            el.clear()
    return out


def convert(
    gpkg: str | Path,
    out: str | Path,
    region=None,
    lenient: bool = False,
    check: bool = False,
    progress: bool = True,
) -> Conversion:
    """Convert a nuPlan map (optionally cropped to a shapely ``region``) into ``out`` (.net.xml)."""
    from networks.nuplan.crop import crop  # noqa: PLC0415
    from networks.nuplan.plainxml import to_plain  # noqa: PLC0415
    from networks.nuplan.reader import read_map  # noqa: PLC0415

    out = Path(out).expanduser()
    if not out.name.endswith(".net.xml"):
        raise UserError(f"output must be a .net.xml path, got {out}")
    if not out.parent.exists():
        raise UserError(f"output directory {out.parent} does not exist")
    stages = ["read", "validate", "crop", "plain xml", "netconvert", "index", "export"] + (["check"] if check else [])
    bar = _Stages(stages, progress)
    try:
        bar.next("read")
        raw = read_map(gpkg)
        bar.done()
        bar.next("validate")
        m = build_map(raw, lenient=lenient)
        bar.done()
        bar.next("crop")
        if region is not None:
            m = crop(m, region)
        if m.n_lanes == 0:
            raise UserError(f"{raw.path}: no usable lanes")
        bar.done()
        bar.next("plain xml")
        plain = to_plain(m)
        if plain.skipped and not lenient:
            raise UserError(f"{raw.path}: {plain.skipped[0]}")
        bar.done()
        bar.next("netconvert")
        with tempfile.TemporaryDirectory(prefix="nuplan-", dir=out.parent) as tmp:
            tmpd = Path(tmp)
            for name, text in plain.files.items():
                (tmpd / name).write_text(text)
            run_tool("netconvert", ["--node-files", "map.nod.xml", "--edge-files", "map.edg.xml",
                                    "--connection-files", "map.con.xml", *NETCONVERT_OPTIONS,
                                    "--output-file", str(out.resolve())], cwd=tmpd)
        _patch_location(out, m.crs)
        bar.done()
        bar.next("index")
        links = sumo_connections(out)
        conns: dict[int, Link] = {}
        missing = []
        for fid, (fe, fl, te, tl) in plain.conn_link.items():
            key = (f"{fe}_{fl}", f"{te}_{tl}")
            if key in links:
                via, tls, idx = links[key]
                conns[fid] = Link(key[0], key[1], via, tls, idx)
            else:
                missing.append(fid)
        ids = IdMap(str(raw.path), m.crs, dict(plain.lane_sumo), conns, dict(plain.intersection_node))
        ids.save(idmap_path(out))
        bar.done()
        bar.next("export")
        dpath = drivable_path(out)
        write_drivable(m.drivable, dpath)
        bar.done()
        skipped = [str(p) for p in (*m.skipped, *plain.skipped)]
        skipped += [f"layer lane_connectors, fid {f}: SUMO built no connection" for f in missing]
        result = Conversion(out, idmap_path(out), dpath, m, ids, skipped, list(m.notes))
        if check:
            bar.next("check")
            from networks.nuplan.fidelity import fidelity_report  # noqa: PLC0415

            result.report = fidelity_report(m, out, ids, skipped)
            out.with_name(stem(out) + ".report.json").write_text(json.dumps(result.report, indent=1))
            bar.done()
        return result
    finally:
        bar.close()


def summary(conv: Conversion) -> str:
    """One line for the CLI."""
    m = conv.map
    tls = len({c.tl for c in conv.ids.connectors.values() if c.tl})
    return (f"{conv.net}: {len(conv.ids.lanes)} lanes, {len(conv.ids.connectors)} connections "
            f"({int(np.sum([bool(s) for s in m.conn_stop_lines]))} signalised, {tls} traffic lights), "
            f"{len(conv.skipped)} skipped")
