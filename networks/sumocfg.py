"""Your own SUMO files beside a network: route files (the background demand) and a .sumocfg that names both.

One reading of each, so `run`, `stress`, grids and scene files agree: `--routes` takes route files
(comma-separated, as SUMO's own `route-files`) or a `.sumocfg` (its route-files); `--network X.sumocfg`
is its net-file (and, where no `--routes` is given, `run` and `stress` take its route-files too). Paths
inside a .sumocfg are relative to it, as SUMO reads them. Any problem is one UserError line naming the file.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from .errors import UserError
from .files import check_xml, expect, reading
from .user_demand import parse_time

SUMOCFG_SUFFIXES = (".sumocfg", ".sumo.cfg")
CONFIG_ROOTS = ("configuration", "sumoConfiguration")  # SUMO's root, and the one of old SUMO versions
ROUTES_HINT = "give a SUMO route file (<routes>...</routes>) or a .sumocfg"


def is_sumocfg(text: str | Path) -> bool:
    return str(text).lower().endswith(SUMOCFG_SUFFIXES)


@dataclass(frozen=True)
class SumoConfig:
    """The inputs of a .sumocfg this project uses: its files, its time window and step length (its outputs are
    the run directory's business)."""

    path: Path
    net: Path | None
    routes: list[Path]
    additional: list[Path] = field(default_factory=list)
    begin: float | None = None  # s, <time><begin>
    end: float | None = None  # s, <time><end>
    step_length: float | None = None  # s, <time><step-length>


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
    routes, additional = _values(root, "route-files"), _values(root, "additional-files")
    files = [(path.parent / v).resolve() for v in nets + routes + additional]
    for f in files:
        if not f.is_file():
            raise UserError(f"{what} {path} names {f.name}, which does not exist ({f})")
    times = {}
    for option in ("begin", "end", "step-length"):
        values = _values(root, option)
        if values:
            times[option] = parse_time(values[-1])
            expect(times[option] is not None, path, what, f"has {option} {values[-1]!r}, which is not a time")
    cfg = SumoConfig(path, files[0] if nets else None, files[len(nets):len(nets) + len(routes)],
                     files[len(nets) + len(routes):], times.get("begin"), times.get("end"), times.get("step-length"))
    if cfg.begin is not None and cfg.end is not None and cfg.begin >= cfg.end:
        raise UserError(f"{what} {path}: begin {cfg.begin:g} s is not before its end {cfg.end:g} s")
    return cfg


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


BRIDGE_STEP = 0.1  # s: the one step length of the bridge (its history, plans and planners are 10 Hz)

# what an additional file may hold that writes output or only measures: left out of a run (its outputs are the
# run directory's); everything else (vTypes, routes, signal programs, WAUTs, rerouters, calibrators) is kept
OUTPUT_ELEMENTS = frozenset({
    "e1Detector", "inductionLoop", "e2Detector", "laneAreaDetector", "e3Detector", "entryExitDetector",
    "instantInductionLoop", "edgeData", "laneData", "edgeRelations", "tazRelations", "routeProbe", "vTypeProbe",
    "timedEvent", "busStopOutput"})
OUTPUT_ATTRIBUTES = {"calibrator": ("output", "routeProbe"), "variableSpeedSign": ("output",)}
FILE_ATTRIBUTES = ("file", "href")  # paths inside an additional file, relative to it


def check_step_length(cfg: SumoConfig) -> None:
    """A configuration at another step length than the bridge's is refused on one line."""
    if cfg.step_length is not None and abs(cfg.step_length - BRIDGE_STEP) > 1e-9:
        raise UserError(f"SUMO configuration {cfg.path} has step-length {cfg.step_length:g} s; the bridge steps "
                        f"at {BRIDGE_STEP:g} s (its agent history, plans and planners are 10 Hz): set "
                        f"<step-length value=\"{BRIDGE_STEP:g}\"/> or leave it out")


def kept_additional(files: str, out_dir: Path) -> list[Path]:
    """The additional files (comma-joined paths) as a run loads them: each as it is, or, where it holds outputs
    or detectors, a copy in `out_dir` without them (paths inside it made absolute)."""
    out: list[Path] = []
    for k, name in enumerate(f for f in files.split(",") if f):
        path = Path(name)
        with reading(path, "additional file"):
            tree = ET.parse(path)
        changed = _strip(tree.getroot(), path.parent)
        if not changed:
            out.append(path)
            continue
        copy = Path(out_dir) / f"additional{k}.{path.name}"
        tree.write(copy, encoding="unicode")
        out.append(copy)
    return out


def _strip(el: ET.Element, base: Path) -> bool:
    changed = False
    for child in list(el):
        if child.tag in OUTPUT_ELEMENTS:
            el.remove(child)
            changed = True
            continue
        for attr in OUTPUT_ATTRIBUTES.get(child.tag, ()):
            if attr in child.attrib:
                del child.attrib[attr]
                changed = True
        for attr in FILE_ATTRIBUTES:
            value = child.get(attr)
            if value and not Path(value).is_absolute():
                child.set(attr, str((base / value).resolve()))
                changed = True
        changed = _strip(child, base) or changed
    return changed
