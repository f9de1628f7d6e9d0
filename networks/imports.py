"""Networks converted by netconvert from OpenStreetMap (.osm) and OpenDRIVE (.xodr) files, cached.

OSM follows SUMO's own recipe (tools/osmBuild.py): SUMO's type map, ramps guessed, junction clusters
joined, signals guessed; only roads a passenger car may drive are kept (cycleways, footpaths and rail are
dropped; a road's own bicycle lane or sidewalk stays as a lane LaneMap leaves out). Both keep the source's
geo projection (netconvert writes it into the net's <location>). A failure is one UserError line.
"""
from __future__ import annotations

from pathlib import Path

from networks.digests import content_sha256
from networks.cache import cached_build
from networks.errors import UserError
from networks.sumo_tools import SumoToolError, run_tool, sumo_home

IMPORT_VERSION = 1
OSM_SUFFIXES = (".osm", ".osm.xml", ".osm.gz", ".osm.xml.gz")
XODR_SUFFIXES = (".xodr",)
NET_NAME = "import.net.xml"
ERROR_LINES = 3  # netconvert's last error lines in the one-line message

OSM_OPTIONS = [
    "--geometry.remove", "--ramps.guess", "--junctions.join",
    "--tls.guess-signals", "--tls.discard-simple", "--tls.join",
    "--output.original-names", "--output.street-names",
    "--keep-edges.by-vclass", "passenger", "--remove-edges.isolated",
]
XODR_OPTIONS = ["--keep-edges.by-vclass", "passenger"]
COMMON_OPTIONS = ["--no-turnarounds", "--no-warnings"]


def import_kind(text: str) -> str | None:
    """'osm', 'xodr' or None, from the file name."""
    low = text.lower()
    if low.endswith(OSM_SUFFIXES):
        return "osm"
    if low.endswith(XODR_SUFFIXES):
        return "xodr"
    return None


def _typemap(name: str) -> list[str]:
    home = sumo_home()
    typ = home / "data" / "typemap" / name if home is not None else None
    return ["--type-files", str(typ)] if typ is not None and typ.is_file() else []


def _args(kind: str, src: Path, out: Path) -> list[str]:
    if kind == "osm":
        return ["--osm-files", str(src), *_typemap("osmNetconvert.typ.xml"), *OSM_OPTIONS, *COMMON_OPTIONS,
                "--output-file", str(out)]
    return ["--opendrive-files", str(src), *_typemap("opendriveNetconvert.typ.xml"), *XODR_OPTIONS,
            *COMMON_OPTIONS, "--output-file", str(out)]


def _error_tail(err: SumoToolError) -> str:
    """netconvert's last error lines, joined on one line."""
    lines = [ln.strip() for ln in str(err).splitlines()[1:] if ln.strip()]
    errors = [ln for ln in lines if ln.lower().startswith(("error", "fatal"))] or lines
    return " | ".join(errors[-ERROR_LINES:]) or "no output"


def _has_edges(net: Path) -> bool:
    """Whether netconvert wrote at least one normal edge (an OSM file of footways yields none)."""
    with open(net, "rb") as fh:
        for line in fh:
            if b"<edge " in line and b'function="internal"' not in line:
                return True
    return False


def convert_import(src: str | Path, kind: str | None = None) -> Path:
    """The cached .net.xml of an OSM or OpenDRIVE file (converted on first use)."""
    path = Path(src).expanduser()
    kind = kind or import_kind(str(path))
    what = {"osm": "OpenStreetMap file", "xodr": "OpenDRIVE file"}.get(kind or "")
    if what is None:
        raise UserError(f"{path} is neither an OpenStreetMap (.osm) nor an OpenDRIVE (.xodr) file")
    if not path.is_file():
        raise UserError(f"{what} not found: {path}")
    path = path.resolve()

    def build(d: Path) -> None:
        try:
            run_tool("netconvert", _args(kind, path, d / NET_NAME), cwd=d)
        except SumoToolError as err:
            tail = _error_tail(err)
            if "no edges loaded" in tail.lower() or "no nodes loaded" in tail.lower():
                raise UserError(f"{what} {path} has no road a passenger car may drive (netconvert: {tail})") from None
            raise UserError(f"netconvert could not convert {what} {path}: {tail}") from None
        if not (d / NET_NAME).is_file() or not _has_edges(d / NET_NAME):
            raise UserError(f"{what} {path} has no road a passenger car may drive (netconvert kept no edge)")

    params = {"kind": kind, "sha256": content_sha256(path), "name": path.name}
    return cached_build(f"import-{kind}", params, IMPORT_VERSION, NET_NAME, build)
