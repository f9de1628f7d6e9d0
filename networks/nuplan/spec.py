"""``MAP.gpkg[@X,Y,R | @X0,Y0,X1,Y1]`` network specs: convert once, then reuse the cached net.

The cache key is the map file (absolute path, size, mtime), the crop and the converter and SUMO
versions, so editing the map or upgrading SUMO converts again.
"""

from __future__ import annotations

from pathlib import Path

from networks.cache import cached_build
from networks.errors import UserError

NET_NAME = "map.net.xml"


def is_nuplan_spec(text: str) -> bool:
    return text.split("@", 1)[0].endswith(".gpkg")


def parse_spec(text: str) -> tuple[Path, tuple[float, ...] | None]:
    """(map path, crop numbers or None); UserError for a malformed crop."""
    from networks.nuplan.crop import parse_floats  # noqa: PLC0415

    path_text, _, crop_text = text.partition("@")
    if not crop_text:
        return Path(path_text).expanduser(), None
    n = crop_text.count(",") + 1
    if n not in (3, 4):
        raise UserError(f"network '{text}': expected MAP.gpkg@X,Y,R or MAP.gpkg@X0,Y0,X1,Y1")
    return Path(path_text).expanduser(), parse_floats(crop_text, n, f"network '{text}'")


def resolve_nuplan(text: str, progress: bool = False) -> Path:
    """The cached .net.xml converted from a nuPlan map spec (converting it on first use)."""
    from networks.nuplan.convert import CONVERTER_VERSION, convert  # noqa: PLC0415
    from networks.nuplan.crop import around, bbox  # noqa: PLC0415

    path, numbers = parse_spec(text)
    if not path.is_file():
        raise UserError(f"nuPlan map not found: {path}")
    region = None
    if numbers is not None:
        region = around(*numbers) if len(numbers) == 3 else bbox(*numbers)
    st = path.resolve().stat()
    params = {"map": str(path.resolve()), "size": st.st_size, "mtime_ns": st.st_mtime_ns,
              "crop": list(numbers) if numbers else None}
    return cached_build("nuplan", params, CONVERTER_VERSION, NET_NAME,
                        lambda d: convert(path, d / NET_NAME, region=region, progress=progress))
