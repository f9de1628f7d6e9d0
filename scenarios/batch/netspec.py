"""Network factor levels: presets, generator-family members, .net.xml files, nuPlan map regions.

A level is resolved to a .net.xml path on the driver (generated members through the network cache)
and identified by what defines it plus a digest of the network's content, so the run hash changes
when the road does, not when the file moves or is rebuilt (netconvert's header comment holds a
timestamp and is left out of the digest).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from networks.digests import net_digest
from networks.errors import UserError
from networks.reference import NUPLAN, PRESET, NetworkRef
from networks.highway import HighwayParams
from networks.presets import PRESETS, resolve_network
from networks.urban import UrbanGridParams

from .values import expand, fail

FAMILIES: dict[str, type] = {"highway": HighwayParams, "urban-grid": UrbanGridParams}


@dataclass(frozen=True)
class NetworkSpec:
    """One network level of a grid."""

    kind: str  # "preset", "family", "file" or "region"
    value: str  # preset name, family name, file path or region string
    params: tuple[tuple[str, Any], ...] = ()  # family parameters the grid set (the rest default)

    @property
    def label(self) -> str:
        if self.kind == "family":
            inner = ",".join(f"{k}={v}" for k, v in self.params)
            return f"{self.value}({inner})" if inner else self.value
        if self.kind == "file":
            return Path(self.value).name
        return self.value

    def family_params(self):
        return FAMILIES[self.value](**dict(self.params))

    def resolve(self) -> Path:
        """The .net.xml path on this machine (built and cached when generated)."""
        if self.kind == "family":
            return self.family_params().build()
        return resolve_network(self.value)

    def identity(self) -> dict:
        """What defines the network, apart from its content digest."""
        if self.kind == "family":
            return {"family": self.value, "params": dataclasses.asdict(self.family_params())}
        if self.kind == "preset":
            params = PRESETS[self.value]
            return {"preset": self.value, "family": type(params).__name__, "params": dataclasses.asdict(params)}
        if self.kind == "region":
            return {"region": self.value}
        return {"file": True}  # a file is its content, wherever it lies

    def factors(self) -> dict[str, Any]:
        out: dict[str, Any] = {"network": self.label, "net.kind": self.kind}
        if self.kind == "family":
            out["net.family"] = self.value
            out.update({f"net.{k}": v for k, v in self.params})
        return out


def parse_networks(raw: Any, base_dir: Path) -> list[NetworkSpec]:
    """The networks factor: strings (preset, path, region) and family tables, each checked."""
    where = "networks"
    items = raw if isinstance(raw, list) else [raw]
    if not items:
        raise fail(where, "is empty; give at least one network")
    out: list[NetworkSpec] = []
    for i, item in enumerate(items):
        w = f"{where}[{i}]"
        if isinstance(item, str):
            out.append(_parse_string(w, item, base_dir))
        elif isinstance(item, dict):
            out.extend(_parse_family(w, item))
        else:
            raise fail(w, f"{item!r} must be a preset name, a .net.xml path, a MAP.gpkg@X,Y,R region or a "
                          "family table")
    return list(dict.fromkeys(out))


def _parse_string(where: str, text: str, base_dir: Path) -> NetworkSpec:
    try:
        ref = NetworkRef.parse(text, base_dir)
    except UserError as err:
        message = str(err)
        if message.startswith("unknown network"):
            message += f" or a family table ({', '.join(FAMILIES)})"
        raise fail(where, message) from None
    if ref.kind == PRESET:
        return NetworkSpec("preset", ref.text)
    if ref.kind == NUPLAN:
        return NetworkSpec("region", ref.text)  # resolve_network (the nuPlan converter) builds it
    return NetworkSpec("file", ref.text)  # resolve() converts an import (cached) or reads a net-file


def _parse_family(where: str, table: dict) -> list[NetworkSpec]:
    family = table.get("family")
    if family not in FAMILIES:
        raise fail(where, f"family={family!r}; choose one of: {', '.join(FAMILIES)}")
    cls = FAMILIES[family]
    fields = {f.name: f for f in dataclasses.fields(cls)}
    levels: list[tuple[str, list]] = []
    for key, value in table.items():
        if key == "family":
            continue
        if key not in fields:
            raise fail(where, f"unknown {family} parameter {key!r}; choose from: {', '.join(fields)}")
        integer = fields[key].type in ("int", int)
        levels.append((key, expand(f"{where}.{key}", value, integer=integer)))
    specs = []
    for combo in _product(levels):
        params = tuple(combo)
        try:
            cls(**dict(params))  # the generator's own validation, now rather than mid-batch
        except TypeError as err:
            raise fail(where, str(err)) from None
        except UserError as err:
            raise fail(where, f"{err} (in {dict(params)})") from None
        specs.append(NetworkSpec("family", family, params))
    return specs


def _product(levels: list[tuple[str, list]]) -> list[list[tuple[str, Any]]]:
    combos: list[list[tuple[str, Any]]] = [[]]
    for key, values in levels:
        combos = [c + [(key, v)] for c in combos for v in values]
    return combos


@dataclass(frozen=True)
class PreparedNetwork:
    """A network level resolved on the driver: local path, content digest and identity."""

    spec: NetworkSpec
    path: Path
    digest: str

    def identity(self) -> dict:
        return {**self.spec.identity(), "sha256": self.digest}


def prepare(spec: NetworkSpec) -> PreparedNetwork:
    path = spec.resolve()
    return PreparedNetwork(spec, path, net_digest(path))
