"""The id map beside a converted net: nuPlan lane / connector <-> SUMO lane / connection.

Results (lanes in run logs, collisions, link states) trace back to the map through it. Stored as
JSON (``<stem>.idmap.json``); both directions are rebuilt on load, so a round trip is checkable.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from networks.errors import UserError

IDMAP_VERSION = 1


@dataclass(frozen=True)
class Link:
    """The SUMO connection of one nuPlan connector."""

    from_lane: str
    to_lane: str
    via: str  # first internal lane of the connection ('' if SUMO built none)
    tl: str = ""  # traffic light id, '' when unsignalised
    link_index: int = -1  # index into the traffic light's state string


@dataclass
class IdMap:
    source: str
    crs: str
    lanes: dict[int, str]  # nuPlan lane fid -> SUMO lane id
    connectors: dict[int, Link]  # nuPlan connector fid -> SUMO connection
    intersections: dict[int, str] = field(default_factory=dict)  # intersection fid -> SUMO junction id
    sumo_lane_to_nuplan: dict[str, int] = field(init=False, repr=False)
    via_to_connector: dict[str, int] = field(init=False, repr=False)
    pair_to_connector: dict[tuple[str, str], int] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.sumo_lane_to_nuplan = {v: k for k, v in self.lanes.items()}
        self.via_to_connector = {c.via: k for k, c in self.connectors.items() if c.via}
        self.pair_to_connector = {(c.from_lane, c.to_lane): k for k, c in self.connectors.items()}

    def nuplan_of(self, sumo_lane: str) -> tuple[str, int] | None:
        """('lane', fid) or ('connector', fid) for a SUMO lane id (internal lanes of a connection map to its
        connector), None if the lane does not come from the map."""
        if sumo_lane in self.sumo_lane_to_nuplan:
            return "lane", self.sumo_lane_to_nuplan[sumo_lane]
        if sumo_lane in self.via_to_connector:
            return "connector", self.via_to_connector[sumo_lane]
        return None

    def to_json(self) -> dict:
        return {
            "version": IDMAP_VERSION,
            "source": self.source,
            "crs": self.crs,
            "lanes": {str(k): v for k, v in sorted(self.lanes.items())},
            "connectors": {
                str(k): {"from": c.from_lane, "to": c.to_lane, "via": c.via, "tl": c.tl, "link_index": c.link_index}
                for k, c in sorted(self.connectors.items())
            },
            "intersections": {str(k): v for k, v in sorted(self.intersections.items())},
        }

    def save(self, path: Path) -> Path:
        path.write_text(json.dumps(self.to_json(), indent=1))
        return path

    @classmethod
    def load(cls, path: str | Path) -> IdMap:
        try:
            data = json.loads(Path(path).read_text())
            return cls(
                source=data["source"],
                crs=data["crs"],
                lanes={int(k): v for k, v in data["lanes"].items()},
                connectors={int(k): Link(c["from"], c["to"], c["via"], c["tl"], int(c["link_index"]))
                            for k, c in data["connectors"].items()},
                intersections={int(k): v for k, v in data.get("intersections", {}).items()},
            )
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise UserError(f"cannot read id map {path}: {exc}") from exc


def idmap_path(net: Path) -> Path:
    """``OUT.net.xml`` -> ``OUT.idmap.json``."""
    return net.with_name(stem(net) + ".idmap.json")


def stem(net: Path) -> str:
    name = net.name
    for suffix in (".net.xml.gz", ".net.xml", ".xml"):
        if name.endswith(suffix):
            return name[: -len(suffix)]
    return net.stem
