"""Your own SUMO files beside a network: route files (the background demand) and a .sumocfg that names both.

One reading of each, so `run`, `stress`, grids and scene files agree: `--routes` takes route files
(comma-separated, as SUMO's own `route-files`) or a `.sumocfg` (its route-files); `--network X.sumocfg`
is its net-file (and, where no `--routes` is given, `run` and `stress` take its route-files too). Paths
inside a .sumocfg are relative to it, as SUMO reads them. Any problem is one UserError line naming the file.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from .errors import UserError
from .files import check_xml, expect, reading

SUMOCFG_SUFFIXES = (".sumocfg", ".sumo.cfg")
CONFIG_ROOTS = ("configuration", "sumoConfiguration")  # SUMO's root, and the one of old SUMO versions
ROUTES_HINT = "give a SUMO route file (<routes>...</routes>) or a .sumocfg"


def is_sumocfg(text: str | Path) -> bool:
    return str(text).lower().endswith(SUMOCFG_SUFFIXES)


@dataclass(frozen=True)
class SumoConfig:
    """The inputs of a .sumocfg this project uses (additional files, outputs and times are SUMO's business)."""

    path: Path
    net: Path | None
    routes: list[Path]


def _values(root: ET.Element, option: str) -> list[str]:
    """An option's comma- or space-separated values, as <option value="..."/> anywhere in the file."""
    out: list[str] = []
    for el in root.iter(option):
        out += [v for v in el.get("value", "").replace(",", " ").split() if v]
    return out


def read_sumocfg(path: str | Path, what: str = "SUMO configuration") -> SumoConfig:
    """The net-file and route-files of a .sumocfg, made absolute and checked to exist."""
    path = Path(path).expanduser().resolve()
    with reading(path, what):
        root = ET.parse(path).getroot()
    expect(root.tag in CONFIG_ROOTS, path, what, f"has root <{root.tag}>, expected <configuration>")
    nets = _values(root, "net-file")
    expect(len(nets) <= 1, path, what, "names more than one net-file")
    files = [(path.parent / v).resolve() for v in nets + _values(root, "route-files")]
    for f in files:
        if not f.is_file():
            raise UserError(f"{what} {path} names {f.name}, which does not exist ({f})")
    return SumoConfig(path, files[0] if nets else None, files[len(nets):])


def config_net(path: str | Path) -> Path:
    """The net-file of a .sumocfg (`--network X.sumocfg`)."""
    cfg = read_sumocfg(path)
    if cfg.net is None:
        raise UserError(f"SUMO configuration {cfg.path} names no net-file (<net-file value=\"...\"/>)")
    return cfg.net


def check_routes(text: str, what: str = "--routes", base: str | Path | None = None) -> str:
    """Route files, comma-separated, or a .sumocfg (its route-files), relative to `base` (default: the working
    directory): each checked to be a SUMO <routes> file; returned as the comma-joined absolute paths."""
    base = Path.cwd() if base is None else Path(base)
    names = [t.strip() for t in str(text).split(",") if t.strip()]
    if not names:
        raise UserError(f"{what}: names no route file")
    files: list[Path] = []
    for name in names:
        path = Path(name).expanduser()
        path = (path if path.is_absolute() else base / path).resolve()
        if is_sumocfg(path):
            cfg = read_sumocfg(path, f"{what} file")
            if not cfg.routes:
                raise UserError(f"{what} file {path} names no route-files (<route-files value=\"...\"/>)")
            files += cfg.routes
        else:
            files.append(path)
    for f in files:
        check_xml(f, "routes", f"{what} file", ROUTES_HINT)
    return ",".join(str(f) for f in dict.fromkeys(files))
