"""The observation contract: ego-centric arrays in the Diffusion Planner layout.

Diffusion Planner: Zheng et al., Diffusion-Based Planning for Autonomous Driving with Flexible Guidance (ICLR
2025), and its public code.

ONE builder makes them, live in the closed loop and offline from recorded logs, so training and
closed loop never disagree about features. Sizes are defaults; models store their configuration.
Lanes are cut into short segments (nuPlan lanes are tens of metres long; a SUMO highway lane may be
kilometres), pre-sampled once per network, so a call is a distance sort plus a frame transform.
A signalised junction lane's traffic-light one-hot is the history's state of its link at that step
(networks.signals); every other lane's is "unknown", as nuPlan marks lanes no light controls.
"""
from __future__ import annotations

import weakref
from dataclasses import asdict, dataclass, field

import numpy as np

from networks.lanemap import LaneMap
from networks.routes import intended_lanes
from networks.signals import UNKNOWN

from .frames import into_frame, points_out_of, rotate_into, vectors_into
from .history import AgentHistory
from .vehicle import VehicleParams, center_to_rear_axle

AGENT_FEATURES = 11  # x, y, cos, sin, vx, vy, width, length, one-hot vehicle / pedestrian / bicycle
LANE_FEATURES = 12  # x, y, dx, dy, left dx, dy, right dx, dy, traffic light green / yellow / red / unknown
STATIC_FEATURES = 10
ROUTE_MODES = ("all", "lane")


@dataclass(frozen=True)
class ObservationConfig:
    num_neighbors: int = 32
    past_frames: int = 21
    num_lanes: int = 70
    lane_points: int = 20
    num_route_lanes: int = 25
    num_static: int = 5
    radius: float = 100.0  # lanes and agents farther than this are left out
    segment_length: float = 20.0
    route_mode: str = "all"  # "all": every lane of the route; "lane": the intended lane sequence (observed_route)

    def __post_init__(self) -> None:
        if self.route_mode not in ROUTE_MODES:
            raise ValueError(f"route_mode must be one of {', '.join(ROUTE_MODES)}, not {self.route_mode!r}")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Observation:
    """Ego-centric frame: origin at the ego rear axle, x along its heading. Padding rows are all zero."""

    neighbor_agents_past: np.ndarray  # [N, F, 11], oldest frame first, last = now
    neighbor_mask: np.ndarray  # [N] bool, True = a real agent
    neighbor_ids: list[str]
    lanes: np.ndarray  # [L, P, 12]
    lanes_speed_limit: np.ndarray  # [L, 1] m/s
    lanes_has_speed_limit: np.ndarray  # [L, 1] bool
    lane_mask: np.ndarray  # [L] bool
    route_lanes: np.ndarray  # [R, P, 12]
    route_mask: np.ndarray  # [R] bool
    static_objects: np.ndarray  # [S, 10]
    static_mask: np.ndarray  # [S] bool
    ego_state: np.ndarray  # [4] speed m/s, acceleration m/s^2, yaw rate rad/s, steering rad
    origin: np.ndarray  # [3] world x, y, heading of the ego rear axle: the ego -> world transform
    time: float = 0.0
    config: ObservationConfig = field(default_factory=ObservationConfig)
    # [K] light state of each of the network's signalised links now (networks.signals; the lane one-hots
    # show the same): rule-based planners read it, as nuPlan planners read the traffic-light status
    signals: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int8))

    def to_world(self, xy: np.ndarray) -> np.ndarray:
        """Ego-frame points [..., 2] -> world frame."""
        return points_out_of(xy, self.origin)


@dataclass
class LaneSegments:
    """Every lane cut into segments, sampled once per network (world frame)."""

    points: np.ndarray  # [S, P, 2]
    left: np.ndarray  # [S, P, 2] offset centre -> left boundary
    lane: np.ndarray  # [S] lane index
    speed_limit: np.ndarray  # [S]
    signal: np.ndarray  # [S] row of the lane in lanemap.signals, -1 where no light controls it
    _grids: dict = field(default_factory=dict, repr=False, compare=False)  # radius -> spatial grid (`near`)

    def near(self, xy: np.ndarray, radius: float) -> np.ndarray:
        """Indices (ascending) of every segment that may have a point within `radius` of `xy`: a superset
        of them, from a uniform grid of the segments' centres (cell = radius + the largest segment's reach),
        so that an observation's cost does not grow with the network."""
        grid = self._grids.get(radius)
        if grid is None:
            centre = self.points.mean(axis=1)
            reach = np.sqrt(((self.points - centre[:, None]) ** 2).sum(-1)).max(-1) if len(centre) else np.zeros(0)
            cell = radius + float(reach.max(initial=0.0)) + 1e-6
            ij = np.floor(centre / cell).astype(np.int64)
            cells: dict[tuple[int, int], np.ndarray] = {}
            if len(ij):
                order = np.lexsort((ij[:, 1], ij[:, 0]))
                keys, starts = np.unique(ij[order], axis=0, return_index=True)
                for key, part in zip(keys, np.split(order, starts[1:])):
                    cells[(int(key[0]), int(key[1]))] = part
            grid = self._grids[radius] = (cell, cells, centre, reach)
        cell, cells, centre, reach = grid
        i, j = (int(v) for v in np.floor(np.asarray(xy, float) / cell))
        parts = [cells[k] for k in ((i + di, j + dj) for di in (-1, 0, 1) for dj in (-1, 0, 1)) if k in cells]
        if not parts:
            return np.zeros(0, dtype=np.int64)
        idx = np.sort(np.concatenate(parts))
        d = np.hypot(centre[idx, 0] - xy[0], centre[idx, 1] - xy[1])
        return idx[d <= radius + reach[idx] + 1e-6]

    @classmethod
    def from_lanemap(cls, lm: LaneMap, segment_length: float, n_points: int) -> "LaneSegments":
        ss, lanes = [], []
        for i in range(len(lm.lane_ids)):
            n_seg = max(1, int(np.ceil(lm.length[i] / segment_length - 1e-6)))
            edges = np.linspace(0.0, lm.length[i], n_seg + 1)
            for s0, s1 in zip(edges[:-1], edges[1:]):
                ss.append(np.linspace(s0, s1, n_points))
                lanes.append(i)
        lanes = np.array(lanes, dtype=np.intp)
        n = len(lanes)
        # every point of every segment in one call (the per-point arithmetic is the same as segment by segment)
        xy, heading = lm.to_xy(np.repeat(lanes, n_points), np.concatenate(ss) if ss else np.zeros(0),
                               np.zeros(n * n_points))
        xy, heading = xy.reshape(n, n_points, 2), heading.reshape(n, n_points)
        half = 0.5 * lm.width[lanes][:, None, None]
        lefts = np.stack([-np.sin(heading), np.cos(heading)], -1) * half
        return cls(xy, lefts, lanes, lm.speed_limit[lanes], lm.signals.lane_row(lm.n_lanes)[lanes])


_SHARED: dict[tuple[int, float, int], tuple[weakref.ref, LaneSegments]] = {}


def shared_segments(lm: LaneMap, segment_length: float, n_points: int) -> LaneSegments:
    """The network's segments, cut once per process and LaneMap (LaneMap.from_net shares one per network):
    a run and its rollout, every observer of every run on that network, read the same arrays."""
    key = (id(lm), float(segment_length), int(n_points))
    hit = _SHARED.get(key)
    if hit is not None and hit[0]() is lm:
        return hit[1]
    for k in [k for k, (ref, _) in _SHARED.items() if ref() is None]:
        del _SHARED[k]
    segments = LaneSegments.from_lanemap(lm, segment_length, n_points)
    _SHARED[key] = (weakref.ref(lm), segments)
    return segments


def observed_route(config: ObservationConfig, lanemap: LaneMap, xy: np.ndarray, heading: np.ndarray,
                   route_lanes: np.ndarray) -> np.ndarray:
    """The route lanes the observation shows, given the positions the vehicle passes through (now first).

    Recorded data passes the ego's future positions (the lanes it will drive); the closed loop passes
    the current position only, which names the lane it keeps (or a target lane to change into).
    """
    if config.route_mode == "all" or not len(route_lanes):
        return route_lanes
    visited = lanemap.match(np.asarray(xy, float).reshape(-1, 2), np.asarray(heading, float).reshape(-1),
                            prefer=route_lanes)
    return intended_lanes(lanemap, visited, route_lanes)


class ObservationBuilder:
    """One per network and run: every observer (the ego's planner, the adversary's model) asks it, each
    with its own sizes; the network's lanes are cut into segments once per segment sampling."""

    def __init__(self, lanemap: LaneMap, config: ObservationConfig = ObservationConfig(),
                 ego_params: VehicleParams = VehicleParams()):
        self.lanemap, self.config, self.ego_params = lanemap, config, ego_params
        self._segments: dict[tuple[float, int], LaneSegments] = {}
        self._route_segments: dict[tuple, np.ndarray] = {}

    def segments_for(self, config: ObservationConfig) -> LaneSegments:
        key = (config.segment_length, config.lane_points)
        if key not in self._segments:
            self._segments[key] = shared_segments(self.lanemap, *key)
        return self._segments[key]

    def build(self, history: AgentHistory, ego_id: str, route_lanes: np.ndarray, step: int = -1,
              ego_state: np.ndarray | None = None, exclude: tuple[str, ...] = (),
              first: tuple[str, ...] = (), config: ObservationConfig | None = None) -> Observation:
        """The observation of `ego_id` at `step` of the history (default: the latest), in `config`'s sizes
        (default: the builder's).

        `first`: vehicles listed ahead of the distance order (within the radius), so a model row can
        name them - the adversary is always row 1 of its joint sample.
        """
        cfg = config or self.config
        segments = self.segments_for(cfg)
        step = step % history.num_steps
        ego_col = history.column[ego_id]
        d = history.data
        hx, hy, hh = d["x"][step, ego_col], d["y"][step, ego_col], d["heading"][step, ego_col]
        ox, oy = center_to_rear_axle(hx, hy, hh, self.ego_params)
        origin = np.array([ox, oy, hh])
        c, s = np.cos(hh), np.sin(hh)

        agents, agent_mask, agent_ids = self._neighbors(cfg, history, step, ego_col, origin, c, s, exclude, first)
        links = self._link_codes(history, step)
        near = segments.near(origin[:2], cfg.radius)  # the segments within reach; the rest are never kept
        lanes, lane_mask, limits = self._lanes(cfg, segments, near, cfg.num_lanes, origin, c, s, links)
        route_seg = self._route_segs(segments, cfg, route_lanes)
        route, route_mask, _ = self._lanes(cfg, segments, route_seg[np.isin(route_seg, near)], cfg.num_route_lanes,
                                           origin, c, s, links)
        if ego_state is None:
            ego_state = self._ego_state_from_history(history, step, ego_col)
        return Observation(
            neighbor_agents_past=agents, neighbor_mask=agent_mask, neighbor_ids=agent_ids,
            lanes=lanes, lanes_speed_limit=limits[:, None], lanes_has_speed_limit=(limits > 0)[:, None],
            lane_mask=lane_mask, route_lanes=route, route_mask=route_mask,
            static_objects=np.zeros((cfg.num_static, STATIC_FEATURES)), static_mask=np.zeros(cfg.num_static, bool),
            ego_state=np.asarray(ego_state, float), origin=origin, time=float(history.t[step]), config=cfg,
            signals=links)

    def _route_segs(self, segments: LaneSegments, cfg: ObservationConfig, route_lanes: np.ndarray) -> np.ndarray:
        lanes = np.asarray(route_lanes).reshape(-1)
        key = (cfg.segment_length, cfg.lane_points, lanes.tobytes())
        if key not in self._route_segments:
            if len(self._route_segments) > 64:  # observed routes change as the vehicle drives
                self._route_segments.clear()
            self._route_segments[key] = np.flatnonzero(np.isin(segments.lane, lanes))
        return self._route_segments[key]

    def _neighbors(self, cfg, history, step, ego_col, origin, c, s, exclude, first=()):
        d = history.data
        cols = history.present(step)
        cols = cols[cols != ego_col]
        if exclude:
            cols = np.array([k for k in cols if history.ids[k] not in exclude], dtype=int)
        dist = np.hypot(d["x"][step, cols] - origin[0], d["y"][step, cols] - origin[1])
        keep = dist <= cfg.radius
        rank = dist[keep] - np.isin([history.ids[k] for k in cols[keep]], first) * 1e6
        cols = cols[keep][np.argsort(rank, kind="stable")][: cfg.num_neighbors]
        out = np.zeros((cfg.num_neighbors, cfg.past_frames, AGENT_FEATURES))
        n = len(cols)
        if n:
            w = history.window(step, cfg.past_frames, cols)
            # pad missing past frames with the nearest available (earliest present) state
            first = np.argmax(np.isfinite(w["x"]), axis=0)
            for k, arr in w.items():
                missing = ~np.isfinite(arr)
                arr[missing] = np.broadcast_to(arr[first, np.arange(n)], arr.shape)[missing]
            xy = np.stack(into_frame(w["x"], w["y"], origin[0], origin[1], c, s), -1)
            rel = w["heading"] - origin[2]
            vel = np.stack(rotate_into(w["speed"] * np.cos(w["heading"]), w["speed"] * np.sin(w["heading"]), c, s), -1)
            feats = np.concatenate([xy, np.cos(rel)[..., None], np.sin(rel)[..., None], vel,
                                    np.broadcast_to(history.width[cols], rel.shape)[..., None],
                                    np.broadcast_to(history.length[cols], rel.shape)[..., None],
                                    np.ones_like(rel)[..., None], np.zeros_like(rel)[..., None],
                                    np.zeros_like(rel)[..., None]], axis=-1)
            out[:n] = feats.transpose(1, 0, 2)
        mask = np.zeros(cfg.num_neighbors, bool)
        mask[:n] = True
        return out, mask, [history.ids[k] for k in cols]

    def _link_codes(self, history: AgentHistory, step: int) -> np.ndarray:
        """[K] the links' light states at `step` (all UNKNOWN when the history holds none for this network)."""
        k = len(self.lanemap.signals)
        if history.signals.shape[1] != k:
            return np.full(k, UNKNOWN, dtype=np.int8)
        return history.signals[step].copy()

    @staticmethod
    def _lanes(cfg, seg, candidates: np.ndarray, limit: int, origin, c, s, links: np.ndarray):
        """The `limit` segments of `candidates` nearest the origin as lane features; `links`: [K] light states."""
        out = np.zeros((limit, cfg.lane_points, LANE_FEATURES))
        speed = np.zeros(limit)
        mask = np.zeros(limit, bool)
        if len(candidates):
            rel = seg.points[candidates] - origin[:2]
            dist = np.sqrt((rel ** 2).sum(-1).min(-1))
            keep = dist <= cfg.radius
            chosen = candidates[keep][np.argsort(dist[keep])][:limit]
            n = len(chosen)
            xy = vectors_into(seg.points[chosen] - origin[:2], c, s)
            direction = np.diff(xy, axis=1, append=xy[:, -1:] + (xy[:, -1:] - xy[:, -2:-1]))
            left = vectors_into(seg.left[chosen], c, s)
            out[:n, :, 0:2], out[:n, :, 2:4], out[:n, :, 4:6], out[:n, :, 6:8] = xy, direction, left, -left
            rows = seg.signal[chosen]  # only the chosen segments' lights: no per-network work per call
            light = np.where(rows >= 0, links[np.maximum(rows, 0)] if len(links) else UNKNOWN, UNKNOWN)
            out[np.arange(n), :, 8 + light.astype(np.intp)] = 1.0  # the one-hot, alike on every point of a segment
            speed[:n] = seg.speed_limit[chosen]
            mask[:n] = True
        return out, mask, speed

    def _ego_state_from_history(self, history, step, col) -> np.ndarray:
        """Speed, acceleration, yaw rate from the record (steering unknown offline: 0)."""
        d = history.data
        prev = max(step - 1, 0)
        dh = np.angle(np.exp(1j * (d["heading"][step, col] - d["heading"][prev, col])))
        yaw_rate = dh / history.dt if step > prev else 0.0
        return np.array([d["speed"][step, col], d["accel"][step, col], yaw_rate, 0.0])
