"""PDM-Closed: IDM proposals along the route's centreline, simulated and scored, the best one driven.

Written from the description in Dauner et al., *Parting with Misconceptions about Learning-based Vehicle Motion
Planning* (CoRL 2023), on this project's own parts:

1. **Centreline.** The lanes the route asks the ego to drive from its lane on: along successors on the route,
   changing lanes towards the lane that goes on along the route (a lane drop, an exit, a turn lane) as soon as
   the ego's own lane does not (each change a straight blend over `change_time` of travel, at least
   `change_min_m`), 50 m of the first lane's direction behind the ego, `centreline_m` ahead at least.
2. **Proposals.** IDM rollouts along that centreline at target speeds of 20/40/60/80/100 % of the ego lane's
   speed limit x lateral offsets of -1/0/+1 m from it: 15 (the paper's). The paper's IDM parameters (its code's:
   headway 1.5 s, minimum gap 1 m, acceleration 1.5 m/s^2, deceleration 3 m/s^2). A proposal eases from the
   ego's lateral position onto its offset with a time constant of `lateral_time` (1.5 s, the IDM planner's).
   Its leader: the nearest forecast agent ahead whose centre is within half the two widths plus
   `lateral_clearance` of the proposal's path at that step, or a stop line whose light says stop (as the
   IDM planner reads lights).
3. **Forecast.** Every observed agent at constant velocity along its heading (the paper's).
4. **Simulation.** Each proposal tracked over `proposal_horizon` (4 s at the step, 10 Hz: the paper's) by the
   project's LQR tracker on its kinematic bicycle, the ego's own controller and plant, from the ego's state now
   and as the closed loop tracks a plan (sumo_bridge.tracker.BatchTracking and kinematics.bicycle_step_many:
   LQRTracker.control and bicycle_step on arrays, all proposals at once).
5. **Scoring.** The nuPlan metric definitions this bench scores runs with (sumo_bridge.metric_core, what
   scenarios/metrics calls), on the [proposal, time] arrays: multipliers no at-fault collision, drivable area
   and driving direction; weighted progress (5), TTC within bound (5) and comfort (2), the paper's selection
   (no making-progress or speed-limit term). Progress is along the centreline, as a ratio to the best
   proposal that no multiplier zeroes (the progress metric's 2 m floor). Agents that overlap the ego now are
   left out of collisions and TTC (already in contact: nothing a proposal can change).
6. **Output.** The best-scoring proposal (ties: the first, centreline before offsets, slower first), its IDM
   rollout continued to the full 8 s plan.

Not here (PDM-Closed's code has them): its emergency brake and the route search over roadblocks (the
route's lane graph is searched here instead). `last` holds the last plan's proposals and scores.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from networks.polyline import Polyline
from sumo_bridge import metric_core as mc
from sumo_bridge.controlled import shift_plan
from sumo_bridge.geometry import box_corners
from sumo_bridge.kinematics import bicycle_step_many
from sumo_bridge.observation import Observation
from sumo_bridge.planner import PLAN_HORIZON_S, PlannerContext
from sumo_bridge.tracker import BatchTracking, LQRTracker
from sumo_bridge.trajectory import Trajectory
from sumo_bridge.vehicle import rear_axle_to_center

from .idm import IDMParams, idm_accels, stop_line_gap

WEIGHTS = {"progress": 5.0, "ttc": 5.0, "comfort": 2.0}  # the paper's weighted metrics (nuPlan's weights)
PAPER_IDM = IDMParams(headway=1.5, min_gap=1.0, accel=1.5, decel=3.0)


@dataclass(frozen=True)
class PDMParams:
    speed_fractions: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0)  # of the ego lane's speed limit
    lateral_offsets: tuple[float, ...] = (0.0, -1.0, 1.0)  # m from the centreline, left positive
    proposal_horizon: float = 4.0  # s simulated and scored
    idm: IDMParams = field(default_factory=lambda: PAPER_IDM)
    fallback_speed: float = 15.0  # m/s target where no lane gives a limit (the paper's code's fallback)
    lateral_time: float = 1.5  # s, onto the proposal's offset
    lateral_clearance: float = 0.2  # m beside the two half widths: a leader for a proposal
    change_time: float = 3.0  # s of travel per lane change of the centreline
    change_min_m: float = 25.0  # m, at least
    centreline_m: float = 150.0  # m ahead, beyond the 8 s plan's reach


class PDMClosedPlanner:
    def __init__(self, params: PDMParams = PDMParams(), horizon: float = PLAN_HORIZON_S):
        self.p, self.horizon = params, horizon
        self.last: dict | None = None

    # ------------------------------------------------------------------ run set-up
    def reset(self, context: PlannerContext) -> None:
        self.ctx, self.lm, self.veh = context, context.lanemap, context.vehicle
        self.route = np.asarray(context.route_lanes, int)
        self.route_set = set(int(i) for i in self.route)
        self.signal_row = self.lm.signals.lane_row(self.lm.n_lanes)
        self.changes = self._changes_to_go()
        self.area = self.lm.drivable_area
        self.lane_cache: dict = {}
        self.batch = BatchTracking(LQRTracker(self.veh, context.dt))
        self.last = None
        self.dead_end = -1

    def _changes_to_go(self) -> dict[int, float]:
        """Per route lane, the fewest lane changes that still reach the route's last edge along route lanes."""
        lm, route = self.lm, self.route_set
        goal_edges = {int(lm.edge_index[self.ctx.route_edges[-1]])} if self.ctx.route_edges else set()
        cost = {i: (0.0 if int(lm.edge_of[i]) in goal_edges else math.inf) for i in route}
        for _ in range(len(route) + 1):  # Bellman-Ford on a small graph
            changed = False
            for i in route:
                best = cost[i]
                for j in map(int, lm.successors[i]):
                    if j in route:
                        best = min(best, cost[j])
                for j in (int(lm.left[i]), int(lm.right[i])):
                    if j in route:
                        best = min(best, cost[j] + 1.0)
                if best < cost[i]:
                    cost[i], changed = best, True
            if not changed:
                break
        return cost

    # ------------------------------------------------------------------ centreline
    def _lane_walk(self, lane: int) -> list[tuple[int, bool]]:
        """(lane, reached by a lane change) from `lane` on, following the route; plain successors off it."""
        lm, cost = self.lm, self.changes
        out, total, seen = [(lane, False)], 0.0, {lane}
        cur = lane
        while total < self.p.centreline_m + 200.0 and len(out) < 200:
            c = cost.get(cur, math.inf)
            side = [j for j in (int(lm.left[cur]), int(lm.right[cur])) if j in cost and cost[j] < c and j not in seen]
            succ = [j for j in map(int, lm.successors[cur]) if j not in seen]
            on = [j for j in succ if cost.get(j, math.inf) <= c] if math.isfinite(c) else []
            # change towards the lane that goes on: at once from the ego's own lane, else where the lane ends
            if side and (not on or (c > 0 and len(out) == 1)):
                cur = min(side, key=lambda j: cost[j])
                out.append((cur, True))
            elif on or succ:
                options = on or succ
                nxt = min(options, key=lambda j: (cost.get(j, math.inf), lm.continuation_cost(cur, j)))
                total += float(lm.length[cur])
                cur = nxt
                out.append((cur, False))
            else:
                self.dead_end = cur  # the road ends (the network's edge): no proposal is judged beyond it
                break
            seen.add(cur)
        return out

    def _centreline(self, x: float, y: float, heading: float, v: float) -> tuple[Polyline, float, list[int]]:
        """(the centreline, the ego lane's speed limit, its lanes) from the rear axle pose."""
        lm, veh = self.lm, self.veh
        cx, cy = rear_axle_to_center(x, y, heading, veh)
        lane = int(lm.match(np.array([[cx, cy]]), np.array([heading]), prefer=self.route)[0])
        if lane < 0:  # off every lane: straight ahead
            ahead = np.array([[x - 50 * math.cos(heading), y - 50 * math.sin(heading)],
                              [x + 400 * math.cos(heading), y + 400 * math.sin(heading)]])
            self.dead_end = -1
            return Polyline(ahead), self.p.fallback_speed, []
        self.dead_end = -1
        walk = self._lane_walk(lane)
        cursor = max(float(lm.frenet(np.array([[cx, cy]]), np.array([lane]))[0][0]), 0.0)  # s on the lane in hand
        pieces = []
        for k, (ln, _) in enumerate(walk):
            if k + 1 < len(walk) and walk[k + 1][1]:  # a change from here: a straight blend onto the neighbour
                pieces.append(lm.sample(ln, cursor, cursor, 1))
                cursor = min(cursor + max(self.p.change_min_m, self.p.change_time * v),
                             float(lm.length[walk[k + 1][0]]))
                continue
            pts = lm.centerline(ln)
            if cursor > 0.0:
                along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
                pts = np.vstack([lm.sample(ln, cursor, cursor, 1), pts[along > cursor + 1e-6]])
            pieces.append(pts)
            cursor = 0.0
        pts = np.vstack(pieces)
        u = pts[min(1, len(pts) - 1)] - pts[0]
        norm = float(np.linalg.norm(u))
        u = u / norm if norm > 1e-6 else np.array([math.cos(heading), math.sin(heading)])
        line = Polyline(np.vstack([pts[0] - 50.0 * u, pts]))
        # the stretch the plan can reach (a lane can be kilometres of points: every projection pays for them)
        s_ego = float(line.project(np.array([[x, y]]))[0][0])
        ahead = max(self.p.centreline_m, v * self.horizon + 60.0)
        keep = (line.s >= s_ego - 50.0) & (line.s <= s_ego + ahead)
        inner = np.flatnonzero(keep)
        lo, hi = (max(inner[0] - 1, 0), min(inner[-1] + 1, len(line.s) - 1)) if len(inner) else (0, len(line.s) - 1)
        limit = float(lm.speed_limit[lane])
        return Polyline(line.points[lo:hi + 1]), (limit if limit > 0 else self.p.fallback_speed), [w[0] for w in walk]

    # ------------------------------------------------------------------ plan
    def plan(self, obs: Observation) -> Trajectory:
        p, dt = self.p, self.ctx.dt
        ox, oy, oh = (float(v) for v in obs.origin)
        v0 = max(float(obs.ego_state[0]), 0.0)
        path, limit, lanes = self._centreline(ox, oy, oh, v0)
        s0, d0 = (float(a[0]) for a in path.project(np.array([[ox, oy]])))
        agents = self._forecast(obs)
        n = int(round(self.horizon / dt))
        k_score = int(round(p.proposal_horizon / dt))
        t = np.arange(n + 1) * dt

        # proposals: [P] target speeds and offsets (offsets outer, speeds inner)
        offsets = np.repeat(np.asarray(p.lateral_offsets, float), len(p.speed_fractions))
        targets = np.tile(np.asarray(p.speed_fractions, float), len(p.lateral_offsets)) * limit
        d = offsets[:, None] + (d0 - offsets[:, None]) * np.exp(-t / p.lateral_time)[None]  # [P, n+1]
        s, speed = self._idm_rollout(obs, path, lanes, s0, v0, targets, d, agents, n)
        refs = self._references(path, s, d, speed, t, oh)

        states = self._simulate(refs, obs, k_score)
        scores, parts = self._score(states, path, agents, k_score)
        best = int(np.argmax(scores))
        self.last = {"scores": scores, "best": best, "targets": targets, "offsets": offsets, "states": states,
                     **parts}
        return refs[best].to_ego(ox, oy, oh)

    def _forecast(self, obs: Observation) -> dict:
        """Observed agents now, in the world frame, and their constant-velocity forecast (box centres)."""
        now = obs.neighbor_agents_past[obs.neighbor_mask, -1]
        xy = obs.to_world(now[:, :2]) if len(now) else np.zeros((0, 2))
        heading = np.arctan2(now[:, 3], now[:, 2]) + float(obs.origin[2])
        return {"xy": xy, "heading": heading, "speed": np.hypot(now[:, 4], now[:, 5]),
                "width": now[:, 6], "length": now[:, 7]}

    @staticmethod
    def _agents_at(agents: dict, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """[N, K] x and y of every agent at times t."""
        c, s = np.cos(agents["heading"]), np.sin(agents["heading"])
        x = agents["xy"][:, :1] + (agents["speed"] * c)[:, None] * t[None]
        y = agents["xy"][:, 1:2] + (agents["speed"] * s)[:, None] * t[None]
        return x, y

    def _idm_rollout(self, obs, path, lanes, s0, v0, targets, d, agents, n):
        """[P, n+1] arc length and speed of every proposal's IDM rollout against the forecast and stop lines."""
        p, veh, dt = self.p, self.veh, self.ctx.dt
        P = len(targets)
        t = np.arange(n + 1) * dt
        ax, ay = self._agents_at(agents, t)
        N = len(agents["speed"])
        if N:
            sa, da = path.project(np.stack([ax.ravel(), ay.ravel()], -1))
            sa, da = sa.reshape(N, n + 1), da.reshape(N, n + 1)
            near = (np.abs(da) < 10.0).any(1)  # only agents that come near the path can lead a proposal
            agents = {k: v[near] for k, v in agents.items()}
            sa, da, N = sa[near], da[near], int(near.sum())
        stop = stop_line_gap(self.lm, self.signal_row, obs.signals, path, s0, veh.front_length, lanes, v0,
                             p.idm.amber_decel) + s0 + veh.front_length
        half = 0.5 * veh.width + 0.5 * agents["width"] + p.lateral_clearance  # [N]
        s = np.empty((P, n + 1)); v = np.empty((P, n + 1))
        s[:, 0], v[:, 0] = s0, v0
        for k in range(n):
            lead_s = np.full(P, stop)  # arc length of the leader's rear (the stop line)
            lead_v = np.zeros(P)
            if N:
                rear = sa[:, k] - 0.5 * agents["length"]
                beside = np.abs(da[:, k][None, :] - d[:, k][:, None]) < half[None, :]  # [P, N]
                ahead = sa[:, k][None, :] > s[:, k][:, None] + veh.center_offset
                cand = np.where(beside & ahead, rear[None, :], np.inf)
                j = np.argmin(cand, axis=1)
                closer = cand[np.arange(P), j] < lead_s
                lead_s = np.where(closer, cand[np.arange(P), j], lead_s)
                lead_v = np.where(closer, agents["speed"][j], lead_v)
            gap = lead_s - s[:, k] - veh.front_length
            a = np.maximum(idm_accels(v[:, k], targets, gap, v[:, k] - lead_v, p.idm), -veh.max_decel)
            nv = np.maximum(v[:, k] + a * dt, 0.0)
            s[:, k + 1] = s[:, k] + 0.5 * (v[:, k] + nv) * dt
            v[:, k + 1] = nv
        return s, v

    @staticmethod
    def _references(path, s, d, speed, t, heading_now) -> list[Trajectory]:
        """World-frame rear-axle trajectories of the proposals."""
        P, K = s.shape
        xy, heading = path.at(s.ravel(), d.ravel())
        xy, heading = xy.reshape(P, K, 2), heading.reshape(P, K)
        ds = np.maximum(np.gradient(s, axis=1), 1e-3)
        heading = heading + np.arctan2(np.gradient(d, axis=1), ds)
        heading[:, 0] = heading_now + mc.wrap_angle(heading[:, 0] - heading_now)
        heading = np.unwrap(heading, axis=1)
        heading[:, 0] = heading_now
        return [Trajectory(t, xy[i, :, 0], xy[i, :, 1], heading[i], "world", speed[i]) for i in range(P)]

    def _simulate(self, refs: list[Trajectory], obs: Observation, k: int) -> dict:
        """[P, k+1] rear-axle states of each proposal tracked from the ego's state now, as the closed loop
        tracks a plan (LQR on the kinematic bicycle, every step along the plan shifted by its age), all at once."""
        dt = self.ctx.dt
        ox, oy, oh = (float(v) for v in obs.origin)
        P = len(refs)
        t = refs[0].t
        rx, ry = np.stack([r.x for r in refs]), np.stack([r.y for r in refs])
        rh, rv = np.stack([r.heading for r in refs]), np.stack([r.speed for r in refs])
        x, y, h = np.full(P, ox), np.full(P, oy), np.full(P, oh)
        v, steer = np.full(P, max(float(obs.ego_state[0]), 0.0)), np.full(P, float(obs.ego_state[3]))
        out = {name: np.empty((P, k + 1)) for name in ("x", "y", "heading", "speed", "accel")}
        out["x"][:, 0], out["y"][:, 0], out["heading"][:, 0], out["speed"][:, 0] = x, y, h, v
        out["accel"][:, 0] = float(obs.ego_state[1])
        for step in range(k):
            keep = shift_plan(refs[0], step * dt).t.shape[0]
            accel, rate = self.batch.control(x, y, h, v, steer, t[-keep:] - step * dt, rx[:, -keep:], ry[:, -keep:],
                                             rh[:, -keep:], rv[:, -keep:])
            x, y, h, v, steer = bicycle_step_many(x, y, h, v, steer, accel, rate, dt, self.veh)
            for name, val in (("x", x), ("y", y), ("heading", h), ("speed", v), ("accel", accel)):
                out[name][:, step + 1] = val
        return out

    # ------------------------------------------------------------------ scoring
    def _score(self, st: dict, path: Polyline, agents: dict, k: int) -> tuple[np.ndarray, dict]:
        """[P] scores of the simulated proposals and every metric's [P] values."""
        veh, dt, lm = self.veh, self.ctx.dt, self.lm
        P, K = st["x"].shape
        t = np.arange(K) * dt
        cx, cy = rear_axle_to_center(st["x"], st["y"], st["heading"], veh)
        ego_c = box_corners(cx, cy, st["heading"], veh.length, veh.width)  # [P, K, 4, 2]
        N = len(agents["speed"])
        ax, ay = self._agents_at(agents, t)  # [N, K]
        ah = np.broadcast_to(agents["heading"][:, None], (N, K))
        agent_c = box_corners(ax, ay, ah, agents["length"][:, None], agents["width"][:, None])  # [N, K, 4, 2]

        # lane occupancy of every pose: the lateral at-fault rule and which tracks TTC reads
        flat_xy = np.stack([cx.ravel(), cy.ravel()], -1)
        lanes = np.asarray(lm.match(flat_xy, st["heading"].ravel()), int)
        one_lane = mc.in_one_lane(lm, lanes, ego_c.reshape(-1, 4, 2), self.lane_cache).reshape(P, K)
        internal = np.where(lanes >= 0, np.asarray(lm.is_internal, bool)[np.maximum(lanes, 0)], False).reshape(P, K)

        # overlaps [P, K, N] (circles first, boxes where they touch); agents in contact now are left out
        overlap = np.zeros((P, K, N), bool)
        if N:
            radius = 0.5 * math.hypot(veh.length, veh.width) + 0.5 * np.hypot(agents["length"], agents["width"])
            dist = np.hypot(cx[:, :, None] - ax.T[None], cy[:, :, None] - ay.T[None])
            pi, ki, ji = np.nonzero(dist <= radius[None, None, :] + 1e-6)
            if len(pi):
                overlap[pi, ki, ji] = mc.overlap_elementwise(ego_c[pi, ki], agent_c[ji, ki])
            overlap &= ~overlap[:, :1, :]
        bearing = mc.bearings(st["x"][:, :, None], st["y"][:, :, None], st["heading"][:, :, None],
                              ax.T[None], ay.T[None])  # [P, K, N]

        # 1. no at-fault collisions
        collision = np.ones(P)
        fault_frame = np.full(P, K)
        for i, j in zip(*np.nonzero(overlap.any(1))):
            f = int(np.argmax(overlap[i, :, j]))
            kind = mc.classify_collision(st["speed"][i, f], agents["speed"][j], False, bearing[i, f, j],
                                         mc.front_hits(ego_c[i, f], agent_c[j, f]))
            if mc.is_at_fault(kind, bool(one_lane[i, f])):
                collision[i], fault_frame[i] = 0.0, min(fault_frame[i], f)
        # 2. drivable area (up to where the road ends, when it ends within reach: the map's edge is no kerb)
        outside = mc.corners_outside(self.area, ego_c).max(-1)  # [P, K]
        if self.dead_end >= 0:
            s_end = float(mc.arc_length_along(path.points, lm.centerline(self.dead_end)[-1:])[0])
            s_box = mc.arc_length_along(path.points, flat_xy).reshape(P, K) + 0.5 * veh.length
            outside = np.where(s_box > s_end, 0.0, outside)
        drivable = np.where((outside > mc.MAX_OUTSIDE).any(1), 0.0, 1.0)
        # 3. driving direction: backward progress along each frame's lane over 1 s windows
        dir_lanes = mc.lanes_for_direction(lm, flat_xy, st["heading"].ravel()).reshape(P, K)
        prog = np.zeros((P, K))
        valid = dir_lanes[:, 1:] >= 0
        if valid.any():
            xy = flat_xy.reshape(P, K, 2)
            prog[:, 1:][valid] = mc.progress_on_lanes(lm, xy[:, :-1][valid], xy[:, 1:][valid], dir_lanes[:, 1:][valid])
        sums = mc.window_sums(prog, max(1, int(round(mc.DIRECTION_WINDOW_S / dt))))
        direction = mc.direction_score(np.maximum(0.0, -sums.min(1)))
        multipliers = {"no_at_fault_collisions": collision, "drivable_area": drivable, "driving_direction": direction}
        mult = collision * drivable * direction
        # 4. progress along the centreline, as a ratio to the best proposal no multiplier zeroes
        ends = mc.arc_length_along(path.points, np.stack([cx[:, [0, -1]].ravel(), cy[:, [0, -1]].ravel()], -1))
        raw = np.maximum(ends[1::2] - ends[0::2], 0.0)
        progress = mc.progress_ratio(raw, float(np.max(raw * mult)))
        # 5. TTC within bound: relevant tracks not yet overlapped, ego moving; 0 at an at-fault collision
        collided = np.cumsum(overlap, axis=1) > 0
        cand = mc.relevant_tracks(bearing, ~one_lane | internal) & ~collided
        cand &= (st["speed"] > mc.STOPPED_EGO)[:, :, None]
        ttc_ok = np.where(fault_frame < K, 0.0, 1.0)
        pi, ki, ji = np.nonzero(cand)
        if len(pi):
            first = mc.pair_ttc((cx[pi, ki], cy[pi, ki], st["heading"][pi, ki], st["speed"][pi, ki], veh.length,
                                 veh.width),
                                (ax[ji, ki], ay[ji, ki], agents["heading"][ji], agents["speed"][ji],
                                 agents["length"][ji], agents["width"][ji]), mc.projection_times())
            low = np.zeros(P, bool)
            np.logical_or.at(low, pi, first <= mc.TTC_BOUND + 1e-9)
            ttc_ok = np.where(low, 0.0, ttc_ok)
        # 6. comfort over the simulated proposal
        bad = mc.comfort_violations(mc.comfort_signals(st["speed"], st["accel"], st["heading"], dt))
        comfort = np.where(np.any([b.any(-1) for b in bad.values()], axis=0), 0.0, 1.0)
        weighted = {"progress": progress, "ttc": ttc_ok, "comfort": comfort}
        scores = mc.combine(multipliers, weighted, WEIGHTS)
        return np.nan_to_num(scores, nan=0.0), {"multipliers": multipliers, "weighted": weighted,
                                                "progress_m": raw}
