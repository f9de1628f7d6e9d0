"""Your own demand read before SUMO starts: who departs when and over which edges.

SUMO routes a `<trip>` (and a `<flow>` given by from/to) itself at insertion, by the fastest path over the
network at its speed limits; `fastest_path` follows the same rule for what has to be known before the run:
the ego's route when the ego is taken from the demand, a trip between unconnected edges refused on one
line, how long the network takes to fill (`settle_time`) and which vehicle is a good ego (`choose_ego`).
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .errors import UserError
from .files import reading

if TYPE_CHECKING:
    from .lanemap import LaneMap

MAX_WARMUP = 300.0  # s: the automatic warm-up ends here even where the vehicle count has not settled
SETTLE_WINDOW = 30.0  # s: the count settles when it changes this little over this long
EGO_WINDOW = 120.0  # s after the warm-up in which the automatic ego departs
FLOW_CAP = 20000  # departures expanded per flow (a day of flow at 1 veh/4 s)


@dataclass(frozen=True)
class Departure:
    """One vehicle of the demand: its id as SUMO names it (a flow's k-th: FLOW.k), departure and route."""

    vid: str
    depart: float
    edges: tuple[str, ...]  # () where its route is not over car lanes or not known before the run
    file: str
    tag: str
    ignored: str = ""  # why SUMO will not insert it ("": it will)


def parse_time(text: str | None) -> float | None:
    """A SUMO time: seconds, or H:M:S / D:H:M:S; None for anything else (triggered, now, absent)."""
    if text is None:
        return None
    try:
        return float(text)
    except ValueError:
        parts = text.split(":")
        try:
            values = [float(p) for p in parts]
        except ValueError:
            return None
        if len(values) not in (3, 4):
            return None
        scale = (86400.0, 3600.0, 60.0, 1.0)[-len(values):]
        return float(sum(v * s for v, s in zip(values, scale)))


class Router:
    """Fastest paths between edges over the lanes of the LaneMap's class (travel time at the speed limit)."""

    def __init__(self, lm: LaneMap):
        from scipy.sparse import csr_matrix  # noqa: PLC0415

        from .routes import edge_graph  # noqa: PLC0415

        self.lm = lm
        graph = edge_graph(lm)
        n = len(lm.edge_ids)
        self.length = np.zeros(n)
        speed = np.full(n, 1.0)
        for i in np.flatnonzero(~lm.is_internal):
            e = int(lm.edge_of[i])
            self.length[e] = max(self.length[e], float(lm.length[i]))
            speed[e] = max(speed[e], float(lm.speed_limit[i]))
        self.time = self.length / speed
        rows = [(a, b) for a, outs in graph.items() for b in outs]
        r = np.array([a for a, _ in rows], dtype=int)
        c = np.array([b for _, b in rows], dtype=int)
        self.graph = csr_matrix((self.time[c] + 1e-3, (r, c)), shape=(n, n))
        self._pred: dict[int, np.ndarray] = {}

    def has(self, edge: str) -> bool:
        return edge in self.lm.edge_index

    def path(self, a: str, b: str) -> list[str] | None:
        """The fastest edge path from edge a to edge b (both included), or None where none connects them."""
        from scipy.sparse.csgraph import dijkstra  # noqa: PLC0415

        i, j = self.lm.edge_index[a], self.lm.edge_index[b]
        if i == j:
            return [a]
        if i not in self._pred:
            _, pred = dijkstra(self.graph, indices=i, return_predecessors=True)
            self._pred[i] = pred
        pred = self._pred[i]
        if pred[j] < 0:
            return None
        out = [j]
        while out[-1] != i:
            out.append(int(pred[out[-1]]))
        return [self.lm.edge_ids[k] for k in reversed(out)]

    def via(self, edges: list[str]) -> list[str] | None:
        out: list[str] = [edges[0]]
        for a, b in zip(edges, edges[1:]):
            leg = self.path(a, b)
            if leg is None:
                return None
            out += leg[1:]
        return out

    def travel_time(self, edges: tuple[str, ...]) -> float:
        return float(sum(self.time[self.lm.edge_index[e]] for e in edges))

    def route_length(self, edges: tuple[str, ...]) -> float:
        return float(sum(self.length[self.lm.edge_index[e]] for e in edges))


def _flow_times(el: ET.Element, where: str) -> list[float]:
    """The departure times of a flow's vehicles (random flows at their mean rate)."""
    begin = parse_time(el.get("begin")) or 0.0
    end = parse_time(el.get("end"))
    number = el.get("number")
    period = el.get("period")
    if period is not None and period.startswith("exp("):
        period = str(1.0 / float(period[4:-1]))
    if el.get("vehsPerHour") is not None:
        period = str(3600.0 / max(float(el.get("vehsPerHour")), 1e-9))
    elif el.get("probability") is not None:
        period = str(1.0 / max(float(el.get("probability")), 1e-9))
    try:
        step = float(period) if period is not None else None
        count = int(float(number)) if number is not None else None
    except ValueError:
        raise UserError(f"{where}: a period, vehsPerHour, probability or number that is not a number") from None
    if step is None:
        if count is None:
            return [begin]
        end = begin + 3600.0 if end is None else end
        step = (end - begin) / max(count, 1)
    if end is None:
        end = begin + step * (count if count is not None else FLOW_CAP)
    n = int(min(FLOW_CAP, count if count is not None else math.ceil((end - begin) / max(step, 1e-9))))
    return [begin + k * step for k in range(n) if begin + k * step < end or count is not None]


def read_departures(routes: str, router: Router, what: str = "--routes") -> list[Departure]:
    """Every vehicle, trip and flow vehicle of the route files (comma-joined paths), with its edges over car
    lanes; a trip or flow between car edges that no road connects is one UserError line naming it."""
    out: list[Departure] = []
    for name in (f for f in routes.split(",") if f):
        named: dict[str, tuple[str, ...]] = {}
        last = -math.inf
        with reading(name, f"{what} file"):
            root = ET.parse(name).getroot()
        for el in root:
            if el.tag == "route" and el.get("id"):
                named[el.get("id")] = tuple((el.get("edges") or "").split())
        for el in root:
            if el.tag not in ("vehicle", "trip", "flow"):
                continue
            vid = el.get("id") or ""
            where = f"{what} file {name}: <{el.tag} id=\"{vid}\">"
            edges = _edges(el, named, router, where)
            start = parse_time(el.get("begin" if el.tag == "flow" else "depart"))
            if start is None:
                continue
            ignored = ""
            if start < last:  # SUMO reads a route file in departure order and skips what comes late
                ignored = (f"SUMO skips it: {Path(name).name} is not sorted by departure time (it departs at "
                           f"{start:g} s, after an entry departing at {last:g} s)")
            last = max(last, start)
            if el.tag == "flow":
                out += [Departure(f"{vid}.{k}", t, edges, name, "flow", ignored)
                        for k, t in enumerate(_flow_times(el, where))]
            else:
                out.append(Departure(vid, start, edges, name, el.tag, ignored))
    return sorted(out, key=lambda d: d.depart)


def _edges(el: ET.Element, named: dict[str, tuple[str, ...]], router: Router, where: str) -> tuple[str, ...]:
    inline = el.find("route")
    if inline is not None:
        edges = tuple((inline.get("edges") or "").split())
    elif el.get("route") is not None:
        edges = named.get(el.get("route"), ())
    elif el.get("from") is not None and el.get("to") is not None:
        legs = [el.get("from"), *(el.get("via") or "").split(), el.get("to")]
        if not all(router.has(e) for e in legs):
            return ()  # not a car's trip (or an edge check_route_files names)
        path = router.via(legs)
        if path is None:
            raise UserError(f"{where} goes from edge {legs[0]!r} to edge {legs[-1]!r}, which no road of the "
                            f"network connects for {router.lm.vclass} vehicles (SUMO could not route it)")
        return tuple(path)
    else:
        return ()
    return edges if edges and all(router.has(e) for e in edges) else ()


def in_network(deps: list[Departure], router: Router, t: np.ndarray) -> np.ndarray:
    """Vehicles in the network at times `t`, estimated: each from its departure for its free-flow travel time."""
    if not deps:
        return np.zeros(len(t))
    start = np.array([d.depart for d in deps])
    span = np.array([router.travel_time(d.edges) if d.edges else 60.0 for d in deps])
    start_sorted, stop_sorted = np.sort(start), np.sort(start + span)
    return (np.searchsorted(start_sorted, t, side="right") - np.searchsorted(stop_sorted, t, side="right")).astype(float)


def settle_time(deps: list[Departure], router: Router, begin: float) -> float:
    """Seconds after `begin` until the number of vehicles in the network settles (changes by at most 10 %, or
    three vehicles, over SETTLE_WINDOW s, with vehicles on the road), at most MAX_WARMUP."""
    t = begin + np.arange(0.0, MAX_WARMUP + 1.0, 10.0)
    n = in_network(deps, router, t)
    lag = int(SETTLE_WINDOW / 10.0)
    for k in range(lag, len(t)):
        if n[k] > 0 and abs(n[k] - n[k - lag]) <= max(3.0, 0.1 * n[k]):
            return float(t[k] - begin)
    return MAX_WARMUP


@dataclass(frozen=True)
class EgoChoice:
    departure: Departure
    reason: str


def choose_ego(deps: list[Departure], router: Router, after: float, fits=lambda d: True) -> EgoChoice | None:
    """The vehicle departing within EGO_WINDOW s after `after` (else the first ones after it) whose route is long
    and busy: route length x the mean number of the demand's vehicles over its edges; only those `fits` takes."""
    usable = [d for d in deps if d.edges and d.depart >= after]
    pool = [d for d in usable if d.depart <= after + EGO_WINDOW] or usable[:50]
    if not pool:
        return None
    busy: dict[str, int] = {}
    for d in deps:
        for e in set(d.edges):
            busy[e] = busy.get(e, 0) + 1
    scores = sorted(((router.route_length(d.edges) * float(np.mean([busy[e] for e in d.edges])), -d.depart, d)
                     for d in pool), key=lambda s: (s[0], s[1]), reverse=True)
    best = next((d for _, _, d in scores if fits(d)), None)
    if best is None:
        return None
    length = router.route_length(best.edges)
    mean = float(np.mean([busy[e] for e in best.edges]))
    return EgoChoice(best, f"vehicle {best.vid} of the demand, chosen for a long and busy route: {length:.0f} m over "
                           f"{len(best.edges)} edges, {mean:.0f} vehicles of the demand per edge")


def departure_span(deps: list[Departure]) -> tuple[float, float] | None:
    return (deps[0].depart, deps[-1].depart) if deps else None
