"""Read a nuPlan ``map.gpkg`` with pyogrio and project it into the map's UTM system.

Geometry is stored in lon/lat; the ``meta`` table names the projected CRS (``projectedCoordSystem``).
Everything downstream works in those metres, so SUMO coordinates equal nuPlan coordinates.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely

from networks.errors import UserError
from networks.files import one_line
from networks.nuplan.schema import CRS_KEY, LAYERS

NULL = -1  # integer columns: null becomes -1 (nuPlan fids are >= 0)


@dataclass(eq=False)
class Layer:
    """One table: feature ids, projected shapely geometries (None for attribute tables), columns."""

    name: str
    fids: np.ndarray
    geom: np.ndarray | None
    cols: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.fids)

    def int_col(self, name: str) -> np.ndarray:
        """Integer column with nulls as NULL; string-typed ids ('12') are parsed."""
        raw = self.cols[name]
        if raw.dtype == object:
            out = np.full(len(raw), NULL, dtype=np.int64)
            for i, v in enumerate(raw):
                if v is not None and str(v).strip() not in ("", "nan", "None"):
                    out[i] = int(float(v))
            return out
        vals = raw.astype(float)
        return np.where(np.isfinite(vals), vals, NULL).astype(np.int64)

    def float_col(self, name: str) -> np.ndarray:
        """Float column with nulls as NaN."""
        raw = self.cols[name]
        if raw.dtype == object:
            return np.array([np.nan if v in (None, "") else float(v) for v in raw], dtype=float)
        return raw.astype(float)

    def str_col(self, name: str) -> list[str]:
        return ["" if v is None or (isinstance(v, float) and np.isnan(v)) else str(v) for v in self.cols[name]]


@dataclass(eq=False)
class RawMap:
    """Every layer the converter uses, projected; ``crs`` is the projected CRS string from meta."""

    path: Path
    crs: str
    meta: dict[str, str]
    layers: dict[str, Layer]

    def __getitem__(self, name: str) -> Layer:
        return self.layers[name]


def _open_layers(path: Path) -> set[str]:
    import pyogrio  # noqa: PLC0415 - heavy import, only when a map is read

    if not path.is_file():
        raise UserError(f"nuPlan map not found: {path}")
    with open(path, "rb") as fh:
        head = fh.read(16)
    if head != b"SQLite format 3\x00":
        raise UserError(f"{path} is not a GeoPackage (not an SQLite file)")
    try:
        with warnings.catch_warnings():  # GDAL warns (bad application_id) on SQLite files that are no GeoPackage
            warnings.simplefilter("ignore", RuntimeWarning)
            info = pyogrio.list_layers(str(path))
    except Exception as exc:  # pyogrio raises its own DataSourceError family
        raise UserError(f"{path} is not a GeoPackage ({one_line(exc)})") from None
    return {str(name) for name in info[:, 0]}


def _read_meta(path: Path) -> dict[str, str]:
    import pyogrio.raw  # noqa: PLC0415

    _info, _fids, _geom, data = pyogrio.raw.read(str(path), layer="meta")
    info_fields = list(_info["fields"])
    if "key" not in info_fields or "value" not in info_fields:
        raise UserError(f"{path}: layer meta has no key/value columns")
    keys, values = data[info_fields.index("key")], data[info_fields.index("value")]
    return {str(k): "" if v is None else str(v) for k, v in zip(keys, values)}


def projected_crs(meta: dict[str, str], path: Path):
    """The pyproj CRS named by meta's projectedCoordSystem; UserError if absent or unknown."""
    from pyproj import CRS  # noqa: PLC0415
    from pyproj.exceptions import CRSError  # noqa: PLC0415

    text = meta.get(CRS_KEY, "").strip()
    if not text:
        raise UserError(f"{path}: layer meta has no {CRS_KEY} (the map's projected CRS)")
    try:
        crs = CRS.from_user_input(text)
    except CRSError as exc:
        raise UserError(f"{path}: layer meta: {CRS_KEY} '{text}' is not a known CRS") from exc
    if not crs.is_projected:
        raise UserError(f"{path}: layer meta: {CRS_KEY} '{text}' is not a projected CRS")
    return crs


def _transformer(storage_crs: str | None, target):
    from pyproj import CRS, Transformer  # noqa: PLC0415

    source = CRS.from_user_input(storage_crs or "EPSG:4326")
    return Transformer.from_crs(source, target, always_xy=True)


def project(geoms: np.ndarray, transformer) -> np.ndarray:
    """Reproject an array of shapely geometries in one vectorised pass (2-D result)."""

    def fn(xy: np.ndarray) -> np.ndarray:
        x, y = transformer.transform(xy[:, 0], xy[:, 1])
        return np.column_stack([x, y])

    return shapely.transform(geoms, fn)


def read_layer(path: Path, name: str, target_crs) -> Layer:
    """One layer, geometry reprojected into target_crs."""
    import pyogrio.raw  # noqa: PLC0415

    info, fids, wkb, data = pyogrio.raw.read(str(path), layer=name, return_fids=True)
    cols = {str(f): np.asarray(d) for f, d in zip(info["fields"], data)}
    if fids is None:
        fids = np.arange(len(data[0]) if data else 0, dtype=np.int64)
    geom = None
    if wkb is not None:
        g = shapely.from_wkb(wkb)
        g = shapely.force_2d(g)
        geom = project(g, _transformer(info.get("crs"), target_crs))
    return Layer(name, np.asarray(fids, dtype=np.int64), geom, cols)


def _guarded(path: Path, fn, *args):
    """fn(*args) on the map; whatever GDAL, shapely or pyproj raise on a damaged file is one line naming it."""
    try:
        return fn(*args)
    except UserError:
        raise
    except Exception as exc:  # noqa: BLE001 - pyogrio/shapely/pyproj error families share no base
        raise UserError(f"nuPlan map {path} is corrupt or truncated ({one_line(exc)})") from None


def read_map(path: str | Path) -> RawMap:
    """Every layer in LAYERS, projected; UserError for a file that is not a nuPlan GeoPackage."""
    path = Path(path).expanduser()
    present = _open_layers(path)
    missing = [name for name in LAYERS if name not in present]
    if missing:
        raise UserError(f"{path}: missing layer{'s' if len(missing) > 1 else ''} {', '.join(missing)}")
    meta = _guarded(path, _read_meta, path)
    crs = projected_crs(meta, path)
    layers = {}
    for name, (gtype, columns) in LAYERS.items():
        if name == "meta":
            continue
        layer = _guarded(path, read_layer, path, name, crs)
        absent = [c for c in columns if c not in layer.cols]
        if absent:
            raise UserError(f"{path}: layer {name} lacks column{'s' if len(absent) > 1 else ''} {', '.join(absent)}")
        if gtype is not None and layer.geom is None:
            raise UserError(f"{path}: layer {name} has no geometry")
        layers[name] = layer
    return RawMap(path, meta[CRS_KEY].strip(), meta, layers)
