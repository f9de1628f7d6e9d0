"""Adversary selection by fixed geometric preconditions, on one snapshot taken before any planner acts.

Fixed rules (not a learned or planner-dependent choice) so that every planner under test meets the same
adversary in the same scene, and a scene without a suitable vehicle is reported, not silently skipped.

Longitudinal positions are arc lengths along the ego's *lane path*: the ego's lane chained backwards
(predecessors) and forwards (successors) within the route lanes, straightest first, as one polyline.
So offsets hold on curves and across edge and junction boundaries. Positions are box centres.

Rules (ghost vehicles and the ego are never candidates):
  cut_in, combined  a vehicle on a lane adjacent (left/right neighbour) to a lane of the ego's path, centre
                    offset along the path in [-behind, +ahead]; the smallest |offset| wins, ties going to
                    the vehicle ahead, then to the smaller id. With `room` > 0 a candidate also needs that
                    bumper gap to the next vehicle (not the ego) on the ego's lane path ahead of it: a cut-in
                    squeezed in just behind a car already in the ego lane clips that car, not a test.
  lead_brake        the leader: the nearest vehicle ahead on the ego's lane path; chosen only when its
                    bumper-to-bumper gap is in [min_gap, max_gap] (a leader outside the window is not
                    skipped for the one behind it, which could not brake in front of the ego).
  intersection      a vehicle not on the ego's lane path whose own path (its lane's successors via
                    LaneMap.route_path), driven at its current speed, crosses the ego's path ahead (driven
                    at the ego's speed) so that both centres reach the crossing within `horizon` seconds;
                    the smallest difference of arrival times wins (ties: earlier crossing, then smaller id).
                    Paths are followed forwards only, so vehicles already past the crossing or moving away
                    never qualify; stopped vehicles (< 0.1 m/s) reach nothing. Crossings are searched only
                    where the other path is off the ego's lane path, so followers never count but merges do.
                    Only the first vehicle of its stream qualifies: one with another vehicle ahead of it before
                    the crossing, on its path or a lane beside it, would be timed into that vehicle; and only one
                    whose path to the crossing no third vehicle crosses within CROSS_TRAFFIC_S of when it would
                    pass there (timed to the ego's arrival): the oncoming traffic of the ego's green, say. Nor
                    may a car the ego follows pass the crossing less than LEADER_GAP_S before the ego: the
                    adversary would have to slip in between the two.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from networks.errors import UserError
from networks.lanemap import LaneMap
from networks.lanewalk import walk
from networks.polyline import Polyline
from sumo_bridge.session import GHOST_PREFIX
from sumo_bridge.states import VehicleStates

RULES = ("cut_in", "lead_brake", "combined", "intersection")
MIN_SPEED = 0.1  # m/s; slower vehicles reach no crossing within the horizon
_MARGIN = 20.0  # m of lane path beyond the windows, so a vehicle just outside is still measured
_EPS = 1e-9


@dataclass
class Selection:
    """The chosen adversary (or None) and why; `details` holds JSON-serialisable values only."""

    rule: str
    vehicle: str | None
    reason: str
    details: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"rule": self.rule, "vehicle": self.vehicle, "reason": self.reason, "details": self.details}


@dataclass(frozen=True)
class _Path:
    """A chain of lanes as one polyline: points, arc length at each point, lane of each segment."""

    lanes: list[int]
    points: np.ndarray  # [P, 2]
    arc: np.ndarray  # [P]
    seg_lane: np.ndarray  # [P-1]


def _path(lm: LaneMap, lanes: list[int]) -> _Path:
    """Concatenated centrelines; duplicate points dropped the way Polyline drops them (arcs agree)."""
    pts = np.concatenate([lm.centerline(i) for i in lanes])
    tag = np.concatenate([np.full(len(lm.centerline(i)), i) for i in lanes])
    keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6])
    pts, tag = pts[keep], tag[keep]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    return _Path(list(lanes), pts, arc, tag[1:])  # a segment belongs to the lane of its end point


def _chain(lm: LaneMap, lane: int, allowed: set[int], length: float, forward: bool) -> list[int]:
    """Lanes after (or before) `lane` within `allowed`, straightest first, each once, until `length` m are covered."""
    return walk(lm, lane, length, forward=forward, allowed=allowed, revisit=False)[1:]


def _cut(p: _Path, s0: np.ndarray | float, s1: np.ndarray | float):
    """Segments of the path between arc lengths s0 and s1: start, end [K, 2], distance from s0 at the start [K],
    lane [K]."""
    a = np.maximum(p.arc[:-1], s0)
    b = np.minimum(p.arc[1:], s1)
    keep = b > a
    seg_len = np.diff(p.arc)
    k = np.flatnonzero(keep & (seg_len > 0))
    d = (p.points[k + 1] - p.points[k]) / seg_len[k, None]
    start = p.points[k] + (a[k] - p.arc[k])[:, None] * d
    end = p.points[k] + (b[k] - p.arc[k])[:, None] * d
    return start, end, a[k] - s0, p.seg_lane[k]


def _crossings(e0, e1, ea, c0, c1, ca):
    """All segment intersections between ego segments [M] and other segments [K]: (row, col, ego distance,
    other distance), distances measured from each path's start."""
    r, q = e1 - e0, c1 - c0
    w = c0[None] - e0[:, None]
    cross = lambda a, b: a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]  # noqa: E731
    den = cross(r[:, None], q[None])
    with np.errstate(divide="ignore", invalid="ignore"):
        t = cross(w, q[None]) / den
        u = cross(w, r[:, None]) / den
    hit = (np.abs(den) > 1e-12) & (t >= -_EPS) & (t <= 1 + _EPS) & (u >= -_EPS) & (u <= 1 + _EPS)
    row, col = np.nonzero(hit)
    t, u = np.clip(t[row, col], 0, 1), np.clip(u[row, col], 0, 1)
    de = ea[row] + t * np.linalg.norm(r[row], axis=1)
    dc = ca[col] + u * np.linalg.norm(q[col], axis=1)
    return row, col, de, dc


def _check_args(rule: str, ahead: float, behind: float, room: float, min_gap: float, max_gap: float,
                horizon: float) -> None:
    if rule not in RULES:
        raise UserError(f"unknown adversary rule {rule!r}; choose one of {', '.join(RULES)}")
    for name, v in (("ahead", ahead), ("behind", behind), ("room", room), ("min_gap", min_gap), ("max_gap", max_gap)):
        if not (np.isfinite(v) and v >= 0):
            raise UserError(f"{name}={v!r}, expected a finite number >= 0")
    if min_gap > max_gap:
        raise UserError(f"min_gap={min_gap!r} is larger than max_gap={max_gap!r}")
    if not (np.isfinite(horizon) and horizon > 0):
        raise UserError(f"horizon={horizon!r}, expected a finite number > 0 s")


def select_adversary(rule: str, states: VehicleStates, ego_id: str, lanemap: LaneMap, route_lanes: np.ndarray, *,
                     ahead: float = 40.0, behind: float = 15.0, room: float = 0.0, min_gap: float = 8.0,
                     max_gap: float = 60.0, horizon: float = 8.0) -> Selection:
    """Pick the adversary for `rule` from one snapshot (see the module docstring for the preconditions)."""
    _check_args(rule, ahead, behind, room, min_gap, max_gap, horizon)
    if ego_id not in states.ids:
        raise UserError(f"ego {ego_id!r} is not among the {len(states)} vehicles of the snapshot")
    lm = lanemap
    ids = [str(i) for i in states.ids]
    xy = np.column_stack([np.asarray(states.x, float), np.asarray(states.y, float)])
    heading = np.asarray(states.heading, float)
    speed = np.asarray(states.speed, float)
    length = np.asarray(states.length, float)
    e = ids.index(ego_id)
    other = np.array([i != e and not v.startswith(GHOST_PREFIX) for i, v in enumerate(ids)], bool)
    lanes, s_lane, _d = lm.locate(xy, heading)
    ego_lane = int(lanes[e])
    base = {"ego_lane": lm.lane_ids[ego_lane] if ego_lane >= 0 else None, "considered": int(other.sum())}
    if ego_lane < 0:
        return Selection(rule, None, "the ego is on no lane of the network", base)
    allowed = {int(i) for i in np.asarray(route_lanes).reshape(-1)} | {ego_lane}
    fwd = max(ahead, max_gap + length.max(initial=0.0), speed[e] * horizon) + _MARGIN
    back = behind + length.max(initial=0.0) + _MARGIN
    ahead_lanes = _chain(lm, ego_lane, allowed, fwd - (lm.length[ego_lane] - s_lane[e]), True)
    path_lanes = _chain(lm, ego_lane, allowed, back - s_lane[e], False)[::-1] + [ego_lane] + ahead_lanes
    path = _path(lm, path_lanes)
    s_all, lat_all = Polyline(path.points).project(xy)
    lon = s_all - s_all[e]
    ctx = _Ctx(lm, ids, other, lanes, s_lane, lon, lat_all, speed, length, e, path, s_all[e], base, xy)
    if rule in ("cut_in", "combined"):
        return _cut_in(rule, ctx, ahead, behind, room)
    if rule == "lead_brake":
        return _lead_brake(ctx, min_gap, max_gap)
    return _intersection(ctx, horizon)


@dataclass(frozen=True)
class _Ctx:
    """What every rule needs from the snapshot (rows are vehicles of the snapshot)."""

    lm: LaneMap
    ids: list[str]
    other: np.ndarray  # [N] candidate mask (not ego, not ghost)
    lanes: np.ndarray  # [N] matched lane or -1
    s_lane: np.ndarray  # [N] arc length on that lane
    lon: np.ndarray  # [N] centre offset along the ego's lane path (ego = 0)
    lat: np.ndarray  # [N] lateral offset from the ego's lane path (> 0 left)
    speed: np.ndarray
    length: np.ndarray
    ego: int
    path: _Path
    s_ego: float  # the ego's arc length on the path
    base: dict
    xy: np.ndarray | None = None  # [N, 2] box centres


def _on_path(c: _Ctx) -> np.ndarray:
    """[N] mask of the candidates (not the ego) on a lane of the ego's lane path."""
    return c.other & (c.lanes >= 0) & np.isin(c.lanes, c.path.lanes)


def _room_ahead(c: _Ctx, i: int, on_path: np.ndarray) -> float:
    """Bumper gap from vehicle i to the next vehicle (not the ego) on the ego's lane path ahead of it (inf: none)."""
    on = np.flatnonzero(on_path & (c.lon > c.lon[i]))
    if on.size == 0:
        return float("inf")
    j = min(on, key=lambda k: float(c.lon[k]))
    return float(c.lon[j] - c.lon[i] - 0.5 * (c.length[i] + c.length[j]))


def _cut_in(rule: str, c: _Ctx, ahead: float, behind: float, room: float) -> Selection:
    lm, path = c.lm, np.asarray(c.path.lanes)
    left, right = lm.left[path], lm.right[path]
    side = np.where(np.isin(c.lanes, left[left >= 0]), 1, np.where(np.isin(c.lanes, right[right >= 0]), -1, 0))
    side[c.lanes < 0] = 0
    window = f"-{behind:g}..+{ahead:g} m"
    cand = np.flatnonzero(c.other & (side != 0) & (c.lon >= -behind) & (c.lon <= ahead))
    on_path = _on_path(c)
    gaps = {int(i): _room_ahead(c, int(i), on_path) for i in cand} if room > 0 else {}
    listed = [{"id": c.ids[i], "longitudinal": round(float(c.lon[i]), 3), "side": int(side[i]),
               "lane": lm.lane_ids[int(c.lanes[i])],
               **({"room": round(gaps[int(i)], 3)} if np.isfinite(gaps.get(int(i), np.inf)) else {})} for i in cand]
    details = {**c.base, "window": [-behind, ahead], "candidates": listed}
    if cand.size == 0:
        if not ((left >= 0) | (right >= 0)).any():
            return Selection(rule, None, f"the ego's lane has no adjacent lane (no vehicle in an adjacent lane within {window})", details)
        return Selection(rule, None, f"no vehicle in an adjacent lane within {window}", details)
    if room > 0:
        details["room"] = room
        cand = np.array([i for i in cand if gaps[int(i)] >= room], int)
        if cand.size == 0:
            return Selection(rule, None, f"no vehicle in an adjacent lane within {window} has {room:g} m of room "
                             "in the ego lane ahead of it", details)
    best = min(cand, key=lambda i: (abs(float(c.lon[i])), c.lon[i] < 0, c.ids[i]))
    where = "left" if side[best] > 0 else "right"
    details.update(longitudinal=float(c.lon[best]), lateral=float(c.lat[best]), side=int(side[best]),
                   lane=lm.lane_ids[int(c.lanes[best])])
    reason = (f"{c.ids[best]}: closest of {cand.size} vehicle(s) in an adjacent lane within {window} "
              f"({c.lon[best]:+.1f} m, {where})")
    return Selection(rule, c.ids[best], reason, details)


def _lead_brake(c: _Ctx, min_gap: float, max_gap: float) -> Selection:
    lm = c.lm
    ahead = np.flatnonzero(_on_path(c) & (c.lon > 0))
    details = {**c.base, "window": [min_gap, max_gap]}
    if ahead.size == 0:
        reach = c.path.arc[-1] - c.s_ego
        return Selection("lead_brake", None, f"no leader on the ego's lane path within {reach:.0f} m", details)
    lead = min(ahead, key=lambda i: (float(c.lon[i]), c.ids[i]))
    gap = float(c.lon[lead] - 0.5 * (c.length[lead] + c.length[c.ego]))
    details.update(leader=c.ids[lead], gap=gap, longitudinal=float(c.lon[lead]), lane=lm.lane_ids[int(c.lanes[lead])])
    if not (min_gap <= gap <= max_gap):
        return Selection("lead_brake", None, f"leader {c.ids[lead]} has a bumper gap of {gap:.1f} m, "
                         f"outside {min_gap:g}..{max_gap:g} m", details)
    return Selection("lead_brake", c.ids[lead], f"{c.ids[lead]}: leader at a bumper gap of {gap:.1f} m "
                     f"(window {min_gap:g}..{max_gap:g} m)", details)


STREAM_HALF_WIDTH = 4.5  # m either side of a candidate's path: its lane and the lanes beside it


def _first_of_stream(c: _Ctx, p: _Path, i: int, to_crossing: float) -> bool:
    """No other vehicle ahead of vehicle i before its crossing, on its path or the lanes beside it: timed to
    the crossing it would run into that car's back, or into one turning across it from the next lane (measured:
    the adversary's own at-fault collisions at the urban grid were all such cars, within 1 s of the take-over)."""
    others = np.flatnonzero(c.other & (np.arange(len(c.ids)) != i) & (c.lanes >= 0))
    if not len(others):
        return True
    line = Polyline(p.points)
    s_i = float(line.project(c.xy[i:i + 1])[0][0])
    s, lat = line.project(c.xy[others])
    ahead = (s > s_i) & (s < s_i + to_crossing + 0.5 * c.length[i])
    return not np.any(ahead & (np.abs(lat) < STREAM_HALF_WIDTH))


CROSS_TRAFFIC_S = 1.5  # s: a third vehicle this close in time to the candidate's passing is in its way


def _reach(c: _Ctx, i: int, horizon: float, memo: dict) -> tuple[_Path, tuple]:
    """Vehicle i's lane path ahead (straightest walk) and its segments within `horizon` s at its speed, once per
    selection: the candidates' crossings with the ego and the cross-traffic check read the same."""
    if i not in memo:
        reach = float(c.speed[i]) * horizon
        p = _path(c.lm, c.lm.route_path(int(c.lanes[i]), float(c.s_lane[i]) + reach))
        memo[i] = p, _cut(p, c.s_lane[i], c.s_lane[i] + reach)
    return memo[i]


def _clear_of_cross_traffic(c: _Ctx, i: int, to_crossing: float, t_ego: float, horizon: float, memo: dict) -> bool:
    """No third vehicle (at its speed along its own lane path) crosses vehicle i's path before i's crossing with the
    ego's within CROSS_TRAFFIC_S of when i, timed to that crossing, would pass there. Timed to the ego it would run
    into that vehicle first (measured at the nuPlan intersection: a red-runner from the ego's left crossing the
    oncoming lanes, green like the ego's, hit the oncoming car in 10 of its 17 at-fault runs)."""
    own0, own1, own_a, _ = _cut(_reach(c, i, horizon, memo)[0], c.s_lane[i], c.s_lane[i] + to_crossing)
    if not len(own0):
        return True
    for j in np.flatnonzero(c.other & (c.lanes >= 0) & (c.speed >= MIN_SPEED)):
        if j == i:
            continue
        q0, q1, qa, _ = _reach(c, int(j), horizon, memo)[1]
        if not len(q0):
            continue
        _, _, d_i, d_j = _crossings(own0, own1, own_a, q0, q1, qa)
        if np.any(np.abs(d_j / c.speed[j] - t_ego * d_i / max(to_crossing, _EPS)) < CROSS_TRAFFIC_S):
            return False
    return True


LEADER_GAP_S = 2.5  # s: a car ahead of the ego crossing this shortly before it leaves the adversary no room


def _clear_of_leaders(c: _Ctx, to_crossing: float, t_ego: float) -> bool:
    """No vehicle ahead of the ego on its lane path (at its speed) passes the crossing less than LEADER_GAP_S before
    the ego. Timed to the ego, the adversary would have to slip in between, and it needs about that long to clear the
    ego's lane (its own length and the lane's width, ~8 m, at ~5 m/s, and then the leader's length). Measured at the urban
    grid: the one scene whose adversary was at fault, for every ego, hit the car the ego followed by 2.0 s. A leader
    predicted to cross after the ego is not counted: at constant speeds that is a queue at a light, which moves."""
    lead = np.flatnonzero(_on_path(c) & (c.lon > 0.0) & (c.lon < to_crossing))
    t_lead = (to_crossing - c.lon[lead]) / np.maximum(c.speed[lead], MIN_SPEED)
    before = t_lead[t_lead <= t_ego]
    return not len(before) or bool(t_ego - before.max() >= LEADER_GAP_S)


def _intersection(c: _Ctx, horizon: float) -> Selection:
    lm, e = c.lm, c.ego
    details = {**c.base, "horizon": horizon}
    v_e = float(c.speed[e])
    if v_e < MIN_SPEED:
        return Selection("intersection", None, f"the ego is stopped ({v_e:.2f} m/s): it reaches no crossing "
                         f"within {horizon:g} s", details)
    on_path = set(c.path.lanes)
    cand = [int(i) for i in np.flatnonzero(c.other & (c.lanes >= 0) & (c.speed >= MIN_SPEED))
            if int(c.lanes[i]) not in on_path]
    e0, e1, ea, _ = _cut(c.path, c.s_ego, c.s_ego + v_e * horizon)
    segs, owner, memo = [], [], {}
    for i in cand:
        s0, s1, sa, sl = _reach(c, i, horizon, memo)[1]
        off = ~np.isin(sl, list(on_path))
        segs.append((s0[off], s1[off], sa[off]))
        owner.append(np.full(int(off.sum()), i))
    none = f"no vehicle off the ego's lane path whose path crosses the ego's with both arriving within {horizon:g} s"
    if not segs or not len(e0):
        return Selection("intersection", None, none, details)
    c0, c1, ca = (np.concatenate([s[k] for s in segs]) for k in range(3))
    who = np.concatenate(owner)
    row, col, de, dc = _crossings(e0, e1, ea, c0, c1, ca)
    veh = who[col]
    te, tc = de / v_e, dc / c.speed[veh]
    ok = (te <= horizon + 1e-6) & (tc <= horizon + 1e-6)
    if not ok.any():
        return Selection("intersection", None, none, details)
    row, veh, de, dc, te, tc = row[ok], veh[ok], de[ok], dc[ok], te[ok], tc[ok]
    free = np.array([_first_of_stream(c, memo[int(v)][0], int(v), float(d)) for v, d in zip(veh, dc)], bool)
    if not free.any():
        return Selection("intersection", None, f"every crossing vehicle follows another one to the crossing "
                         f"(within {horizon:g} s)", details)
    row, veh, de, dc, te, tc = row[free], veh[free], de[free], dc[free], te[free], tc[free]
    clear = np.array([_clear_of_cross_traffic(c, int(v), float(d), float(t), horizon, memo)
                      for v, d, t in zip(veh, dc, te)], bool)
    if not clear.any():
        return Selection("intersection", None, f"every crossing vehicle would meet other cross traffic before the "
                         f"ego (within {CROSS_TRAFFIC_S:g} s)", details)
    row, veh, de, te, tc = row[clear], veh[clear], de[clear], te[clear], tc[clear]
    alone = np.array([_clear_of_leaders(c, float(d), float(t)) for d, t in zip(de, te)], bool)
    if not alone.any():
        return Selection("intersection", None, f"the ego follows another car through every crossing (less than "
                         f"{LEADER_GAP_S:g} s ahead of it): an adversary timed to the ego would meet that car", details)
    row, veh, de, te, tc = row[alone], veh[alone], de[alone], te[alone], tc[alone]
    dt = np.abs(te - tc)
    order = np.lexsort((np.maximum(te, tc), dt, veh))  # per vehicle: smallest dt, then earliest crossing
    first = order[np.unique(veh[order], return_index=True)[1]]
    ranked = sorted(first, key=lambda k: (float(dt[k]), float(max(te[k], tc[k])), c.ids[veh[k]]))
    listed = [{"id": c.ids[veh[k]], "t_ego": round(float(te[k]), 3), "t_adversary": round(float(tc[k]), 3),
               "dt": round(float(dt[k]), 3)} for k in ranked]
    k = ranked[0]
    i = int(veh[k])
    frac = (de[k] - ea[row[k]]) / max(np.linalg.norm(e1[row[k]] - e0[row[k]]), 1e-12)
    point = e0[row[k]] + np.clip(frac, 0, 1) * (e1[row[k]] - e0[row[k]])
    details.update(candidates=listed, t_ego=float(te[k]), t_adversary=float(tc[k]), dt=float(dt[k]),
                   crossing=[float(point[0]), float(point[1])], lane=lm.lane_ids[int(c.lanes[i])])
    reason = (f"{c.ids[i]}: its path crosses the ego's, arrivals {te[k]:.1f} s (ego) and {tc[k]:.1f} s, "
              f"the closest of {len(ranked)} crossing vehicle(s)")
    return Selection("intersection", c.ids[i], reason, details)
