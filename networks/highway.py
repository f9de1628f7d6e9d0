"""Highway generator: SUMO plain XML built with netconvert.

Geometry is laid out along a reference curve, the left border (median) of the carriageway, so
lanes spread to the right and a lane that appears or disappears is always the rightmost one
(SUMO lane 0). Main carriageway edges are named ``main.0 .. main.K`` (entry to exit); ramps are
``onramp`` and ``offramp``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal
from xml.sax.saxutils import quoteattr

import numpy as np

from networks.cache import cached_build
from networks.errors import UserError
from networks.sumo_tools import run_tool

GENERATOR_VERSION = 1
MAX_EDGE_LENGTH = 1000.0  # split long sections so the main road is a chain of a few edges
SAMPLE_SPACING = 2.5  # m between shape points of curved polylines
RAMP_GAP = 30.0  # lateral distance (m) of the far end of a ramp from the carriageway edge
MIN_SECTION = 50.0  # shortest main edge (m) the event layout may create
CURVATURES = ("straight", "constant", "s-curve")


@dataclass(frozen=True)
class Events:
    """Resolved event positions along the road (m), None where the event is off."""

    on_ramp_at: float | None
    off_ramp_at: float | None
    lane_drop_at: float | None

    @property
    def on_ramp(self) -> bool:
        return self.on_ramp_at is not None

    @property
    def off_ramp(self) -> bool:
        return self.off_ramp_at is not None

    @property
    def lane_drop(self) -> bool:
        return self.lane_drop_at is not None


@dataclass(frozen=True)
class HighwayParams:
    """A one-way highway. Positions (``*_at``) are metres along the road; None picks a default."""

    lanes: int = 3
    length: float = 2500.0
    lane_width: float = 3.5
    speed: float = 30.0  # m/s on the main carriageway
    ramp_speed: float = 20.0  # m/s on ramps
    curvature: Literal["straight", "constant", "s-curve"] = "straight"
    radius: float = 800.0  # m, for "constant" and "s-curve"
    on_ramp: bool = False
    on_ramp_at: float | None = None  # start of the acceleration lane (default 30 % of length)
    accel_length: float = 250.0  # m of acceleration lane before it ends
    off_ramp: bool = False
    off_ramp_at: float | None = None  # diverge point (default 75 % of length)
    decel_length: float = 150.0  # m of deceleration lane before the diverge
    ramp_length: float = 200.0  # m of ramp edge
    lane_drop: bool = False
    lane_drop_at: float | None = None  # where the rightmost lane ends (default 55 % of length)

    def __post_init__(self) -> None:
        validate(self)

    def resolved(self) -> Events:
        """Event positions with the defaults filled in (None where the event is off)."""
        return Events(
            on_ramp_at=_default(self.on_ramp, self.on_ramp_at, 0.30 * self.length),
            off_ramp_at=_default(self.off_ramp, self.off_ramp_at, 0.75 * self.length),
            lane_drop_at=_default(self.lane_drop, self.lane_drop_at, 0.55 * self.length),
        )

    def key(self) -> dict[str, Any]:
        """What the cache hashes: all fields, event positions resolved."""
        return {**dataclasses.asdict(self), **dataclasses.asdict(self.resolved())}

    def build(self) -> Path:
        return build_highway(self)


def _default(enabled: bool, value: float | None, fallback: float) -> float | None:
    if not enabled:
        return None
    return float(fallback if value is None else value)


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise UserError(f"invalid highway parameter: {message}")


def validate(p: HighwayParams) -> None:
    """Reject parameters that would give a broken or self-overlapping network."""
    for f in dataclasses.fields(p):
        value = getattr(p, f.name)
        if f.name not in ("curvature", "lanes", "on_ramp", "off_ramp", "lane_drop") and value is not None:
            _check(isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value),
                   f"{f.name}={value!r}, expected a finite number")
    _check(isinstance(p.lanes, int) and 2 <= p.lanes <= 5, f"lanes={p.lanes!r}, expected an integer 2..5")
    _check(200.0 <= p.length <= 50_000.0, f"length={p.length!r}, expected 200..50000 m")
    _check(2.5 <= p.lane_width <= 5.0, f"lane_width={p.lane_width!r}, expected 2.5..5.0 m")
    _check(0.0 < p.speed <= 70.0, f"speed={p.speed!r}, expected 0 < speed <= 70 m/s")
    _check(0.0 < p.ramp_speed <= 70.0, f"ramp_speed={p.ramp_speed!r}, expected 0 < ramp_speed <= 70 m/s")
    _check(p.curvature in CURVATURES, f"curvature={p.curvature!r}, expected one of {', '.join(CURVATURES)}")
    if p.curvature != "straight":
        _check(p.radius >= 100.0, f"radius={p.radius!r}, expected >= 100 m")
        arc = p.length / p.radius / (1 if p.curvature == "constant" else 2)
        _check(arc <= 1.5 * math.pi, f"length/radius turns {math.degrees(arc):.0f} deg per arc, at most 270")
    used = {"accel_length": p.on_ramp, "decel_length": p.off_ramp, "ramp_length": p.on_ramp or p.off_ramp}
    for name in (n for n, on in used.items() if on):
        value = getattr(p, name)
        _check(MIN_SECTION <= value <= 0.5 * p.length, f"{name}={value!r}, expected {MIN_SECTION:.0f}..length/2 m")
    q = p.resolved()
    events: list[tuple[float, float, str]] = []  # (start, end) of the road stretch each event occupies
    if q.on_ramp:
        a = q.on_ramp_at
        _check(a - p.ramp_length >= 0.0, f"on_ramp_at={a} leaves no room for the {p.ramp_length} m ramp")
        events.append((a, a + p.accel_length, "on-ramp acceleration lane"))
    if q.off_ramp:
        b = q.off_ramp_at
        _check(b + p.ramp_length <= p.length, f"off_ramp_at={b} leaves no room for the {p.ramp_length} m ramp")
        events.append((b - p.decel_length, b, "off-ramp deceleration lane"))
    if q.lane_drop:
        events.append((q.lane_drop_at, q.lane_drop_at, "lane drop"))
    for start, end, what in events:
        _check(
            MIN_SECTION <= start and end <= p.length - MIN_SECTION,
            f"{what} at {start:.0f}..{end:.0f} m must stay {MIN_SECTION:.0f} m inside the {p.length:.0f} m road",
        )
    events.sort()
    for (s0, e0, w0), (s1, _e1, w1) in zip(events, events[1:]):
        _check(s1 - e0 >= MIN_SECTION, f"{w0} and {w1} overlap or are closer than {MIN_SECTION:.0f} m")


# --- reference curve ---------------------------------------------------------------------------


def _pieces(p: HighwayParams) -> list[tuple[float, float]]:
    """(length, curvature) pieces of the median; curvature > 0 turns left."""
    if p.curvature == "straight":
        return [(p.length, 0.0)]
    if p.curvature == "constant":
        return [(p.length, 1.0 / p.radius)]
    return [(p.length / 2, 1.0 / p.radius), (p.length / 2, -1.0 / p.radius)]


def reference_curve(p: HighwayParams, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Median position [N,2] and heading [N] at arc lengths u (beyond the ends: extrapolated straight)."""
    u = np.asarray(u, dtype=float)
    xy = np.zeros((u.size, 2))
    heading = np.zeros(u.size)
    x0 = y0 = th0 = u0 = 0.0
    pieces = _pieces(p)
    for k, (length, kappa) in enumerate(pieces):
        first, last = k == 0, k == len(pieces) - 1
        sel = ((u >= u0) | first) & ((u < u0 + length) | last)
        ul = u[sel] - u0
        if kappa == 0.0:
            th = np.full(ul.shape, th0)
            x, y = x0 + ul * math.cos(th0), y0 + ul * math.sin(th0)
        else:
            inside = np.clip(ul, 0.0, length)
            th = th0 + kappa * inside
            x = x0 + (np.sin(th) - math.sin(th0)) / kappa
            y = y0 - (np.cos(th) - math.cos(th0)) / kappa
            extra = ul - inside  # straight extrapolation past the curve's ends
            x, y = x + extra * np.cos(th), y + extra * np.sin(th)
        xy[sel, 0], xy[sel, 1], heading[sel] = x, y, th
        th_end = th0 + kappa * length
        if kappa == 0.0:
            x0, y0 = x0 + length * math.cos(th0), y0 + length * math.sin(th0)
        else:
            x0 += (math.sin(th_end) - math.sin(th0)) / kappa
            y0 -= (math.cos(th_end) - math.cos(th0)) / kappa
        th0, u0 = th_end, u0 + length
    return xy, heading


def _offset_polyline(p: HighwayParams, u: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Points at arc lengths u and lateral offsets d (left positive) from the median."""
    xy, th = reference_curve(p, u)
    return xy + d[:, None] * np.stack([-np.sin(th), np.cos(th)], axis=1)


def _samples(p: HighwayParams, u0: float, u1: float, curved: bool) -> np.ndarray:
    n = max(2, math.ceil((u1 - u0) / SAMPLE_SPACING) + 1) if curved else 2
    return np.linspace(u0, u1, n)


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


# --- layout ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Section:
    """One main carriageway edge between two breakpoints."""

    edge: str
    u0: float
    u1: float
    lanes: int


def main_sections(p: HighwayParams) -> list[Section]:
    """Main edges entry to exit, split at every event boundary and at most MAX_EDGE_LENGTH long."""
    q = p.resolved()
    cuts = {0.0, p.length}
    if q.on_ramp:
        cuts |= {q.on_ramp_at, q.on_ramp_at + p.accel_length}
    if q.off_ramp:
        cuts |= {q.off_ramp_at - p.decel_length, q.off_ramp_at}
    if q.lane_drop:
        cuts.add(q.lane_drop_at)
    ordered = sorted(cuts)
    points = [ordered[0]]
    for a, b in zip(ordered, ordered[1:]):
        n = max(1, math.ceil((b - a) / MAX_EDGE_LENGTH - 1e-9))
        points.extend(np.linspace(a, b, n + 1)[1:].tolist())
    sections = []
    for i, (a, b) in enumerate(zip(points, points[1:])):
        mid = 0.5 * (a + b)
        lanes = p.lanes - int(q.lane_drop and mid > q.lane_drop_at)
        lanes += int(q.on_ramp and q.on_ramp_at < mid < q.on_ramp_at + p.accel_length)
        lanes += int(q.off_ramp and q.off_ramp_at - p.decel_length < mid < q.off_ramp_at)
        sections.append(Section(f"main.{i}", a, b, lanes))
    return sections


def main_edge_ids(p: HighwayParams) -> list[str]:
    """Main carriageway edges from entry to exit (the route an ego drives end to end)."""
    return [s.edge for s in main_sections(p)]


def _fmt(points: np.ndarray) -> str:
    return " ".join(f"{x:.3f},{y:.3f}" for x, y in points)


def plain_xml(p: HighwayParams) -> dict[str, str]:
    """The nodes, edges and connections files (name -> XML text) for netconvert."""
    q = p.resolved()
    curved = p.curvature != "straight"
    w = p.lane_width
    sections = main_sections(p)
    node_u = [sections[0].u0] + [s.u1 for s in sections]
    node_xy = _offset_polyline(p, np.array(node_u), np.zeros(len(node_u)))
    nodes = [(f"m{i}", xy) for i, xy in enumerate(node_xy)]
    edges: list[str] = []
    connections: list[str] = []

    def edge_xml(
        eid: str, frm: str, to: str, lanes: int, speed: float, prio: int, shape: np.ndarray, spread: str
    ) -> str:
        return (
            f'  <edge id="{eid}" from="{frm}" to="{to}" numLanes="{lanes}" speed="{speed:.3f}" '
            f'priority="{prio}" width="{w:.3f}" spreadType="{spread}" shape="{_fmt(shape)}"/>'
        )

    for i, s in enumerate(sections):
        u = _samples(p, s.u0, s.u1, curved)
        shape = _offset_polyline(p, u, np.zeros(u.size))
        edges.append(edge_xml(s.edge, f"m{i}", f"m{i + 1}", s.lanes, p.speed, 10, shape, "right"))
    for prev, nxt in zip(sections, sections[1:]):
        shift = prev.lanes - nxt.lanes  # lanes are aligned at the median (left)
        for lane in range(prev.lanes):
            to_lane = lane - shift
            if 0 <= to_lane < nxt.lanes:
                connections.append(
                    f'  <connection from="{prev.edge}" to="{nxt.edge}" fromLane="{lane}" toLane="{to_lane}"/>'
                )
    by_start = {round(s.u0, 6): (i, s) for i, s in enumerate(sections)}
    by_end = {round(s.u1, 6): (i, s) for i, s in enumerate(sections)}
    ramp_u_curved = True  # ramps bend even on a straight road
    if q.on_ramp:
        i, acc = by_start[round(q.on_ramp_at, 6)]
        d_lane = -(acc.lanes - 0.5) * w  # centre of the acceleration lane (lane 0)
        u = _samples(p, q.on_ramp_at - p.ramp_length, q.on_ramp_at, ramp_u_curved)
        d = d_lane - RAMP_GAP * (1.0 - _smoothstep((u - u[0]) / p.ramp_length))
        shape = _offset_polyline(p, u, d)
        nodes.append(("onramp.start", shape[0]))
        edges.append(edge_xml("onramp", "onramp.start", f"m{i}", 1, p.ramp_speed, 5, shape, "center"))
        connections.append(f'  <connection from="onramp" to="{acc.edge}" fromLane="0" toLane="0"/>')
    if q.off_ramp:
        i, dec = by_end[round(q.off_ramp_at, 6)]
        d_lane = -(dec.lanes - 0.5) * w  # centre of the deceleration lane (lane 0)
        u = _samples(p, q.off_ramp_at, q.off_ramp_at + p.ramp_length, ramp_u_curved)
        d = d_lane - RAMP_GAP * _smoothstep((u - u[0]) / p.ramp_length)
        shape = _offset_polyline(p, u, d)
        nodes.append(("offramp.end", shape[-1]))
        edges.append(edge_xml("offramp", f"m{i + 1}", "offramp.end", 1, p.ramp_speed, 5, shape, "center"))
        connections.append(f'  <connection from="{dec.edge}" to="offramp" fromLane="0" toLane="0"/>')
    node_lines = [
        f'  <node id={quoteattr(nid)} x="{xy[0]:.3f}" y="{xy[1]:.3f}" type="priority"/>' for nid, xy in nodes
    ]
    return {
        "highway.nod.xml": "<nodes>\n" + "\n".join(node_lines) + "\n</nodes>\n",
        "highway.edg.xml": "<edges>\n" + "\n".join(edges) + "\n</edges>\n",
        "highway.con.xml": "<connections>\n" + "\n".join(connections) + "\n</connections>\n",
    }


NETCONVERT_OPTIONS = [
    "--offset.disable-normalization",  # keep source coordinates
    "--no-turnarounds",
    "--geometry.remove", "false",
    "--junctions.corner-detail", "0",
    "--no-warnings",
]


def _write_and_convert(p: HighwayParams, out_dir: Path) -> None:
    files = plain_xml(p)
    for name, text in files.items():
        (out_dir / name).write_text(text)
    run_tool(
        "netconvert",
        [
            "--node-files", "highway.nod.xml",
            "--edge-files", "highway.edg.xml",
            "--connection-files", "highway.con.xml",
            *NETCONVERT_OPTIONS,
            "--output-file", "highway.net.xml",
        ],
        cwd=out_dir,
    )


def build_highway(params: HighwayParams) -> Path:
    """Path of the cached .net.xml for these parameters, building it on first use."""
    return cached_build(
        "highway", params.key(), GENERATOR_VERSION, "highway.net.xml", lambda d: _write_and_convert(params, d)
    )
