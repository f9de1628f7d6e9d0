"""The nuPlan metric definitions as pure array functions: one implementation, two callers.

`scenarios/metrics` scores a whole run log with them; a planner that scores its own proposals (pdm-closed,
planners/pdm_closed.py) calls the same functions on [proposal, time] arrays. Each function here is the
definition nuplan-devkit's nuplan/planning/metrics/ gives (the modules of scenarios/metrics say which, and
where this project departs from it); nothing here knows a run log.
"""
from __future__ import annotations

import numpy as np
import shapely
from scipy.signal import savgol_filter

# ---------------------------------------------------------------- shared
STOPPED_SPEED = 0.05  # m/s, collision classification (nuplan-devkit, nuplan/planning/metrics/utils/collision_utils.py)
BEHIND_ANGLE = np.deg2rad(150.0)  # a track farther off the ego heading than this is behind it


def wrap_angle(a):
    """Angles into [-pi, pi)."""
    return (np.asarray(a, float) + np.pi) % (2.0 * np.pi) - np.pi


def bearings(rear_x, rear_y, heading, x, y) -> np.ndarray:
    """Angle of points (x, y) seen from the ego's rear axle, relative to its heading (broadcasting)."""
    with np.errstate(invalid="ignore"):
        return wrap_angle(np.arctan2(y - rear_y, x - rear_x) - heading)


# ---------------------------------------------------------------- the score
MULTIPLIERS = ("no_at_fault_collisions", "drivable_area", "making_progress", "driving_direction")
WEIGHTS = {"progress": 5.0, "ttc": 5.0, "speed_limit": 4.0, "comfort": 2.0}


def combine(multipliers: dict, weighted: dict, weights: dict | None = None):
    """The weighted score from the multipliers and the weighted metrics' values (scalars or arrays alike):
    product of `multipliers` x the `weights`-weighted mean of `weighted` (default: nuPlan's four)."""
    weights = WEIGHTS if weights is None else weights
    m = np.prod(np.stack([np.asarray(v, float) for v in multipliers.values()]), axis=0)
    w = sum(weights[k] * np.asarray(weighted[k], float) for k in weights) / sum(weights.values())
    return m * w


# ---------------------------------------------------------------- at-fault collisions
AT_FAULT_TYPES = ("stopped-track", "active-front")


def classify_collision(ego_speed: float, track_speed: float, track_static: bool, bearing: float,
                       ego_front_hits_track: bool) -> str:
    """The nuPlan collision type, rules in order."""
    if abs(ego_speed) <= STOPPED_SPEED:
        return "stopped-ego"
    if track_static or abs(track_speed) <= STOPPED_SPEED:
        return "stopped-track"
    if abs(bearing) > BEHIND_ANGLE:
        return "active-rear"
    if ego_front_hits_track:
        return "active-front"
    return "active-lateral"


def is_at_fault(kind: str, ego_in_one_lane: bool) -> bool:
    if kind in AT_FAULT_TYPES:
        return True
    return kind == "active-lateral" and not ego_in_one_lane


def front_hits(ego_corners: np.ndarray, track_corners: np.ndarray) -> bool:
    """Does the ego's front edge (corners 0 and 3) intersect the track's box? ([4, 2] corners each)"""
    front = shapely.LineString(np.asarray(ego_corners)[[0, 3]])
    return bool(shapely.intersects(front, shapely.Polygon(track_corners)))


# ---------------------------------------------------------------- drivable area
MAX_OUTSIDE = 0.3  # m


def corners_outside(drivable_area, corners: np.ndarray) -> np.ndarray:
    """[..., 4] distance of each corner [..., 4, 2] outside `drivable_area` (0 inside)."""
    pts = np.asarray(corners, float).reshape(-1, 2)
    shapely.prepare(drivable_area)
    out = np.zeros(len(pts))
    outside = ~shapely.contains_xy(drivable_area, pts[:, 0], pts[:, 1])
    if outside.any():
        out[outside] = shapely.distance(drivable_area, shapely.points(pts[outside]))
    return out.reshape(np.shape(corners)[:-1])


# ---------------------------------------------------------------- driving direction
DIRECTION_WINDOW_S = 1.0
COMPLIANT_M = 2.0
VIOLATION_M = 6.0


def direction_score(worst_backward_m):
    """1 (below 2 m backward), 0.5 (below 6 m), else 0; scalars or arrays."""
    w = np.asarray(worst_backward_m, float)
    return np.where(w < COMPLIANT_M, 1.0, np.where(w < VIOLATION_M, 0.5, 0.0))


def window_sums(progress: np.ndarray, n: int) -> np.ndarray:
    """[..., T] sums[i] = progress[..., max(0, i - n) : i + 1] (nuplan-devkit's sliding window)."""
    prog = np.nan_to_num(np.asarray(progress, float))
    c = np.concatenate([np.zeros(prog.shape[:-1] + (1,)), np.cumsum(prog, axis=-1)], axis=-1)
    end = np.arange(prog.shape[-1])
    return c[..., end + 1] - c[..., np.maximum(0, end - n)]


def lanes_for_direction(lanemap, xy: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """[P] lane of each point: the nearest regardless of heading (so driving against a lane's direction shows as
    backward progress); on junctions, where internal lanes overlap, the heading-aware match."""
    plain = np.asarray(lanemap.match(xy, None), int)
    internal = np.asarray(lanemap.is_internal, bool)
    on_junction = (plain >= 0) & internal[np.maximum(plain, 0)]
    if on_junction.any():
        headed = np.asarray(lanemap.match(xy[on_junction], np.asarray(heading)[on_junction]), int)
        plain[on_junction] = np.where(headed >= 0, headed, plain[on_junction])
    return plain


def progress_on_lanes(lanemap, xy_from: np.ndarray, xy_to: np.ndarray, lanes: np.ndarray) -> np.ndarray:
    """[P] progress (m) from xy_from to xy_to along each lane's baseline (lanes >= 0)."""
    s, _ = lanemap.frenet(np.concatenate([xy_from, xy_to]), np.concatenate([lanes, lanes]))
    s = np.asarray(s, float)
    return s[len(lanes):] - s[: len(lanes)]


# ---------------------------------------------------------------- progress
MIN_PROGRESS_M = 2.0
MAKING_PROGRESS_RATIO = 0.2


def clean_polyline(xy: np.ndarray) -> np.ndarray:
    xy = np.asarray(xy, float).reshape(-1, 2)
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    if len(xy) > 1:
        keep = np.concatenate([[True], np.linalg.norm(np.diff(xy, axis=0), axis=1) > 1e-9])
        xy = xy[keep]
    return xy


def arc_length_along(path_xy: np.ndarray, points: np.ndarray) -> np.ndarray:
    """[P] arc length of each point's projection onto the polyline `path_xy` [S, 2]; the first and last
    segments are extended so points before the start (after the end) get negative (beyond-length) values."""
    path = clean_polyline(path_xy)
    pts = np.asarray(points, float).reshape(-1, 2)
    if len(path) < 2:
        return np.zeros(len(pts))
    a, b = path[:-1], path[1:]
    seg = b - a
    seg_len = np.linalg.norm(seg, axis=1)
    s0 = np.concatenate([[0.0], np.cumsum(seg_len)])[:-1]
    u = np.einsum("psd,sd->ps", pts[:, None, :] - a[None], seg) / seg_len**2  # [P, S]
    lo = np.zeros(len(seg)); lo[0] = -np.inf
    hi = np.ones(len(seg)); hi[-1] = np.inf
    u = np.clip(u, lo, hi)
    foot = a[None] + u[..., None] * seg[None]
    dist = np.linalg.norm(pts[:, None, :] - foot, axis=-1)
    k = np.argmin(dist, axis=1)
    r = np.arange(len(pts))
    return s0[k] + u[r, k] * seg_len[k]


def path_length(xy: np.ndarray) -> float:
    p = clean_polyline(xy)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def progress_ratio(ego_progress, expert_progress):
    """min(1, max(ego, 2 m) / max(expert, 2 m)), 0 where the ego went back more than 2 m; scalars or arrays."""
    ego, expert = np.asarray(ego_progress, float), np.asarray(expert_progress, float)
    ratio = np.minimum(1.0, np.maximum(ego, MIN_PROGRESS_M) / np.maximum(expert, MIN_PROGRESS_M))
    return np.where(ego < -MIN_PROGRESS_M, 0.0, ratio)


# ---------------------------------------------------------------- TTC
TTC_BOUND = 0.95  # s
TTC_HORIZON = 3.0  # s
TTC_STEP = 0.1  # s
AHEAD_ANGLE = np.deg2rad(30.0)
STOPPED_EGO = 5e-3  # m/s


def relevant_tracks(bearing: np.ndarray, wide: np.ndarray) -> np.ndarray:
    """Which tracks TTC looks at, from their bearings [..., N] and [...] 'ego straddles or is on a junction':
    those ahead (within 30 deg) and, when wide, every one not behind (within 150 deg)."""
    with np.errstate(invalid="ignore"):
        ahead = np.abs(bearing) < AHEAD_ANGLE
        not_behind = np.abs(bearing) <= BEHIND_ANGLE
    return ahead | (np.asarray(wide)[..., None] & not_behind)


def overlap_elementwise(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[P] bool: does box a[i] overlap box b[i]? (the separating-axis test of `geometry.boxes_overlap`, pair
    by pair instead of all pairs). a, b: [P, 4, 2] corners."""
    def normals(c):  # [P, 2, 2] the two edge directions (= normals of the other two edges)
        e = np.stack([c[:, 0] - c[:, 1], c[:, 0] - c[:, 3]], axis=1)
        return e / np.maximum(np.linalg.norm(e, axis=-1, keepdims=True), 1e-12)

    axes = np.concatenate([normals(a), normals(b)], axis=1)  # [P, 4, 2]
    pa = np.einsum("pkd,pad->pak", a, axes)  # [P, 4 axes, 4 corners]
    pb = np.einsum("pkd,pad->pak", b, axes)
    return ~((pa.max(-1) < pb.min(-1)) | (pb.max(-1) < pa.min(-1))).any(-1)


def projection_times(horizon: float = TTC_HORIZON, step: float = TTC_STEP) -> np.ndarray:
    """[K] the projected times tested: step, 2 step, ... below the horizon (the devkit's np.arange)."""
    return np.arange(step, horizon, step)


def pair_ttc(ego: tuple, track: tuple, tau: np.ndarray) -> np.ndarray:
    """[P] first projected time (of `tau`) at which each (ego, track) pair's boxes overlap, both moving at
    constant velocity along their headings; inf if never. `ego`, `track`: (x, y, heading, speed, length,
    width), each [P] (or broadcastable)."""
    from .geometry import box_corners

    ex, ey, eh, ev, el, ew = np.broadcast_arrays(*map(np.asarray, ego))
    tx, ty, th, tv, tl, tw = np.broadcast_arrays(*map(np.asarray, track))
    out = np.full(ex.shape, np.inf)
    if out.size == 0 or len(tau) == 0:
        return out
    evx, evy, tvx, tvy = ev * np.cos(eh), ev * np.sin(eh), tv * np.cos(th), tv * np.sin(th)
    # Bounding circles at each projected step: only (pair, step) whose circles touch get the box test.
    radius = 0.5 * np.hypot(el, ew) + 0.5 * np.hypot(tl, tw)
    px = (tx - ex)[:, None] + (tvx - evx)[:, None] * tau
    py = (ty - ey)[:, None] + (tvy - evy)[:, None] * tau
    pi, ki = np.nonzero(np.hypot(px, py) <= radius[:, None] + 1e-6)
    if len(pi) == 0:
        return out
    s = tau[ki]
    ego_box = box_corners(ex[pi] + evx[pi] * s, ey[pi] + evy[pi] * s, eh[pi], el[pi], ew[pi])
    trk_box = box_corners(tx[pi] + tvx[pi] * s, ty[pi] + tvy[pi] * s, th[pi], tl[pi], tw[pi])
    hit = overlap_elementwise(ego_box, trk_box)
    np.minimum.at(out, pi[hit], s[hit])
    return out


# ---------------------------------------------------------------- comfort
COMFORT_BOUNDS = {  # (lower, upper), strict
    "lon_accel": (-4.05, 2.40),
    "lat_accel": (-4.89, 4.89),
    "yaw_rate": (-0.95, 0.95),
    "yaw_accel": (-1.93, 1.93),
    "lon_jerk": (-4.13, 4.13),
    "jerk": (-8.37, 8.37),
}
# (window in samples, polyorder), the devkit's
ACCEL_FILTER = (8, 2)
JERK_FILTER = (15, 2)
YAW_RATE_FILTER = (5, 2)
YAW_ACCEL_FILTER = (5, 3)
DECIMALS = 8


def savgol(y: np.ndarray, window: int, polyorder: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    """scipy's Savitzky-Golay filter along the last axis as the devkit calls it (mode 'interp'), the window
    cut to the series' length; on a series too short for the polyorder, the polyorder drops."""
    y = np.asarray(y, float)
    n = y.shape[-1]
    if n == 0:
        return np.zeros(y.shape)
    w = min(int(window), n)
    p = min(int(polyorder), w - 1)
    if deriv > p:
        return np.zeros(y.shape)
    return savgol_filter(y, w, p, deriv=deriv, delta=delta, axis=-1)


def comfort_signals(speed: np.ndarray, accel: np.ndarray, heading: np.ndarray, dt: float) -> dict[str, np.ndarray]:
    """The six smoothed comfort signals of series [..., T] (speed, logged longitudinal acceleration, heading)."""
    v = np.nan_to_num(np.asarray(speed, float))
    accel = np.nan_to_num(np.asarray(accel, float)).copy()
    if accel.shape[-1] > 1:  # the first frame's is no measurement (scenarios/metrics/comfort.py)
        accel[..., 0] = accel[..., 1]
    yaw = np.unwrap(np.nan_to_num(np.asarray(heading, float)), axis=-1)
    r = lambda s: np.round(s, DECIMALS)  # noqa: E731
    lon_accel = r(savgol(accel, *ACCEL_FILTER))
    yaw_rate = r(savgol(yaw, *YAW_RATE_FILTER, deriv=1, delta=dt))
    lat_accel = r(v * yaw_rate)
    return {
        "lon_accel": lon_accel,
        "lat_accel": lat_accel,
        "yaw_rate": yaw_rate,
        "yaw_accel": r(savgol(yaw, *YAW_ACCEL_FILTER, deriv=2, delta=dt)),
        "lon_jerk": r(savgol(lon_accel, *JERK_FILTER, deriv=1, delta=dt)),
        "jerk": r(savgol(np.hypot(lon_accel, lat_accel), *JERK_FILTER, deriv=1, delta=dt)),
    }


def comfort_violations(signals: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Per signal, [..., T] bool: outside its bound (the bounds are strict)."""
    return {name: (signals[name] <= lo) | (signals[name] >= hi) for name, (lo, hi) in COMFORT_BOUNDS.items()}


# ---------------------------------------------------------------- lane occupancy
def connected_lanes(lanemap, lane: int, hops: int = 2) -> set[int]:
    """The lane plus its successors and predecessors up to `hops` links away (not its side neighbours)."""
    out, frontier = {int(lane)}, {int(lane)}
    for _ in range(hops):
        nxt = set()
        for l in frontier:
            nxt.update(int(v) for v in lanemap.successors[l])
            nxt.update(int(v) for v in lanemap.predecessors[l])
        frontier = nxt - out
        out |= nxt
    return out


def in_one_lane(lanemap, lanes: np.ndarray, corners: np.ndarray, cache: dict | None = None) -> np.ndarray:
    """[P] bool: every corner of footprint p ([P, 4, 2]) inside lane p (`lanes` [P], -1 none: False) or a lane
    connected to it along the road (LaneMap.contains). `cache`: a dict kept between calls for the connected
    lanes and their bounding boxes. A corner outside a lane's box (grown by its half width and 1 m) is not on
    it: only the pairs inside are asked (the exact test is the costly part, far from a lane most of all)."""
    cache = {} if cache is None else cache
    lanes = np.asarray(lanes, int)
    corners = np.asarray(corners, float)
    rows, corner_idx, cand = [], [], []
    for L in np.unique(lanes[lanes >= 0]):
        L = int(L)
        if L not in cache:
            c = np.fromiter(connected_lanes(lanemap, L), int)
            boxes = np.array([np.concatenate([lanemap.centerline(i).min(0), lanemap.centerline(i).max(0)]) for i in c])
            grow = (0.5 * np.asarray(lanemap.width, float)[c] + 1.0)[:, None]
            cache[L] = (c, boxes + np.hstack([-grow, -grow, grow, grow]))
        c, boxes = cache[L]
        ps = np.flatnonzero(lanes == L)
        pts = corners[ps]  # [p, 4, 2]
        inside = ((pts[:, :, None, 0] >= boxes[:, 0]) & (pts[:, :, None, 1] >= boxes[:, 1])
                  & (pts[:, :, None, 0] <= boxes[:, 2]) & (pts[:, :, None, 1] <= boxes[:, 3]))  # [p, 4, c]
        pi, ki, li = np.nonzero(inside)
        rows.append(ps[pi])
        corner_idx.append(ki)
        cand.append(c[li])
    out = np.zeros(len(lanes), bool)
    if rows:
        rows, corner_idx, cand = map(np.concatenate, (rows, corner_idx, cand))
        corner_in = np.zeros((len(lanes), 4), bool)
        if len(rows):
            inside = np.asarray(lanemap.contains(corners[rows, corner_idx], cand), bool)
            np.logical_or.at(corner_in, (rows, corner_idx), inside)
        out = corner_in.all(1)
    return out
