"""Named networks and the one function that turns a user's network spec into a .net.xml path.

Presets are generated highways, an urban grid and ``nuplan-intersection``: the nuPlan-schema test map of
one signalised 4-way intersection (networks.nuplan.testmaps), converted like any ``MAP.gpkg``, so the
nuPlan converter's junctions can be driven without a real nuPlan map.
"""

from __future__ import annotations

import gzip
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from networks.cache import cached_build
from networks.errors import UserError
from networks.highway import HighwayParams
from networks.urban import UrbanGridParams

TESTMAP_VERSION = 1


@dataclass(frozen=True)
class NuplanTestMap:
    """A nuPlan test map (a name in networks.nuplan.testmaps.TEST_MAPS), written and converted into the cache."""

    map: str = "intersection"

    def build(self) -> Path:
        from networks.nuplan.convert import CONVERTER_VERSION, convert  # noqa: PLC0415 - pyogrio only when needed
        from networks.nuplan.spec import NET_NAME  # noqa: PLC0415
        from networks.nuplan.testmaps import TEST_MAPS  # noqa: PLC0415

        if self.map not in TEST_MAPS:
            raise UserError(f"unknown nuPlan test map '{self.map}'; choose one of: {', '.join(TEST_MAPS)}")

        def write(d: Path) -> None:
            gpkg = TEST_MAPS[self.map](d / f"{self.map}.gpkg")
            convert(gpkg, d / NET_NAME, progress=False)

        params = {"map": self.map, "testmap_version": TESTMAP_VERSION}
        return cached_build("nuplan-testmap", params, CONVERTER_VERSION, NET_NAME, write)


DEFAULT_NETWORK = "highway-3lane"

PRESETS: dict[str, HighwayParams | UrbanGridParams | NuplanTestMap] = {
    "highway-3lane": HighwayParams(lanes=3, length=2500.0),
    "highway-2lane": HighwayParams(lanes=2, length=2500.0),
    "highway-curved": HighwayParams(lanes=3, length=2500.0, curvature="s-curve", radius=800.0),
    "highway-onramp": HighwayParams(lanes=3, length=2500.0, on_ramp=True, on_ramp_at=800.0),
    "highway-offramp": HighwayParams(lanes=3, length=2500.0, off_ramp=True, off_ramp_at=1500.0),
    "highway-lanedrop": HighwayParams(lanes=3, length=2500.0, lane_drop=True, lane_drop_at=1200.0),
    "urban-grid": UrbanGridParams(),
    "nuplan-intersection": NuplanTestMap("intersection"),
}

NET_SUFFIXES = (".net.xml", ".net.xml.gz")


def build_preset(name: str) -> Path:
    """Build (or fetch from the cache) a preset network."""
    if name not in PRESETS:
        raise UserError(f"unknown network preset '{name}'; choose one of: {', '.join(PRESETS)}")
    return PRESETS[name].build()


def _open(path: Path):
    return gzip.open(path, "rb") if path.name.endswith(".gz") else open(path, "rb")


def check_net_file(path: Path) -> Path:
    """Cheap sanity check of a user's .net.xml: exists, is XML, root is <net>, not truncated."""
    if not path.is_file():
        raise UserError(f"network file not found: {path}")
    try:
        with _open(path) as fh:
            _event, root = next(ET.iterparse(fh, events=("start",)))
    except (ET.ParseError, OSError, EOFError, StopIteration) as exc:
        raise UserError(f"network file {path} is not readable XML ({exc})") from exc
    if root.tag != "net":
        raise UserError(f"network file {path} has root <{root.tag}>, expected a SUMO <net>")
    if not path.name.endswith(".gz"):
        with open(path, "rb") as fh:
            fh.seek(max(0, path.stat().st_size - 256))
            if b"</net>" not in fh.read():
                raise UserError(f"network file {path} is truncated (no closing </net>)")
    return path


def resolve_network(spec: "str | Path | NetworkRef") -> Path:
    """A preset name -> its cached build; an existing .net.xml(.gz) path -> that path (checked);
    an OpenStreetMap (.osm) or OpenDRIVE (.xodr) file -> its cached netconvert import; a nuPlan map
    ``MAP.gpkg[@X,Y,R | @X0,Y0,X1,Y1]`` -> its cached conversion (cropped); a ``.sumocfg`` -> its net-file.
    Strings are parsed by networks.reference.NetworkRef, the one place that tells these apart."""
    from networks.reference import NetworkRef  # noqa: PLC0415

    ref = spec if isinstance(spec, NetworkRef) else NetworkRef.parse(spec)
    return ref.resolve()
