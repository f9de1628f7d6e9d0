"""Urban grid generator via netgenerate.

Grid junctions alternate in a checkerboard: traffic lights on one colour, priority junctions on
the other, so every grid has both kinds and intersection-conflict scenarios can pick either.
Junction ids are netgenerate's: column letter + row number (``A0`` bottom-left).
"""

from __future__ import annotations

import dataclasses
import string
from dataclasses import dataclass
from pathlib import Path

from networks.cache import cached_build
from networks.errors import UserError
from networks.sumo_tools import run_tool

GENERATOR_VERSION = 1


@dataclass(frozen=True)
class UrbanGridParams:
    """A square-block grid; ``attach_length`` adds fringe roads so every grid node is a 4-way crossing."""

    columns: int = 4
    rows: int = 4
    block: float = 180.0  # m between junctions
    lanes: int = 2  # per direction
    speed: float = 13.89  # m/s
    attach_length: float = 100.0

    def __post_init__(self) -> None:
        validate(self)

    def build(self) -> Path:
        return build_urban_grid(self)


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise UserError(f"invalid urban-grid parameter: {message}")


def validate(p: UrbanGridParams) -> None:
    """Reject grids netgenerate cannot build or that lack both junction kinds."""
    for name in ("block", "speed", "attach_length"):
        v = getattr(p, name)
        _check(isinstance(v, (int, float)) and not isinstance(v, bool), f"{name}={v!r}, expected a number")
    for name in ("columns", "rows"):
        v = getattr(p, name)
        _check(isinstance(v, int) and 2 <= v <= 26, f"{name}={v!r}, expected an integer 2..26")
    _check(isinstance(p.lanes, int) and 1 <= p.lanes <= 4, f"lanes={p.lanes!r}, expected an integer 1..4")
    _check(30.0 <= p.block <= 2000.0, f"block={p.block!r}, expected 30..2000 m")
    _check(0.0 < p.speed <= 40.0, f"speed={p.speed!r}, expected 0 < speed <= 40 m/s")
    _check(0.0 <= p.attach_length <= 2000.0, f"attach_length={p.attach_length!r}, expected 0..2000 m")


def signalised_junctions(p: UrbanGridParams) -> list[str]:
    """The checkerboard half of the grid junctions that gets traffic lights."""
    return [f"{string.ascii_uppercase[c]}{r}" for c in range(p.columns) for r in range(p.rows) if (c + r) % 2 == 0]


def _generate(p: UrbanGridParams, out_dir: Path) -> None:
    run_tool(
        "netgenerate",
        [
            "--grid",
            "--grid.x-number", str(p.columns),
            "--grid.y-number", str(p.rows),
            "--grid.length", f"{p.block:.3f}",
            "--grid.attach-length", f"{p.attach_length:.3f}",
            "--default.lanenumber", str(p.lanes),
            "--default.speed", f"{p.speed:.3f}",
            "--default-junction-type", "priority",
            "--tls.set", ",".join(signalised_junctions(p)),
            "--no-turnarounds",
            "--offset.disable-normalization",
            "--no-warnings",
            "--output-file", "urban.net.xml",
        ],
        cwd=out_dir,
    )


def build_urban_grid(params: UrbanGridParams) -> Path:
    """Path of the cached .net.xml for this grid, building it on first use."""
    return cached_build(
        "urban-grid", dataclasses.asdict(params), GENERATOR_VERSION, "urban.net.xml", lambda d: _generate(params, d)
    )
