"""The adversary: a chosen SUMO vehicle taken over and driven by guided samples of the diffusion model.

Each replan it asks for a joint (ego + neighbours) sample built around the ego, with the adversary
listed first among the neighbours so it is always model row 1 (the row the scenario's energies
name); it keeps that row, tracks it with LQR on a bicycle model and pushes the pose into SUMO, so
SUMO's followers react to it. Its model is called through the planner guard (sumo_bridge.guard), as the
ego's planner is: a sample that fails or is not finite becomes a braking fallback and an `adversary_fault`
event, one past its budget (its own, not the ego's: a slow sample is no fault of the planner under test)
an `adversary_timeout` event and the fallback for the rest of the run. The adversary goes back to SUMO
(an event says why) once it has collided with the ego - the test is decided, and the model, seeing the
two boxes overlap, would steer it anywhere - or once it leaves the model's view of the ego, where no
energy can steer it and the last plan would drive on blind into whatever is ahead. SUMO then keeps it
in lane at the speed it had, braking only where its safety checks demand: a vehicle just rear-ended
does not speed off again.
"""
from __future__ import annotations

import time

import numpy as np

from networks.lanemap import LaneMap
from planners.diffusion.planner import row_trajectory
from planners.diffusion.stitch import hand_over, stitch
from planners.guidance.planner import GuidedDiffusionPlanner
from sumo_bridge.controlled import ControlledVehicle, centers_to_rear_axle, params_for_size
from sumo_bridge.external import ExternalVehicle
from sumo_bridge.frames import into_frame
from sumo_bridge.geometry import box_corners, boxes_overlap
from sumo_bridge.guard import PlannerFault, PlannerGuard
from sumo_bridge.history import AgentHistory
from sumo_bridge.observation import ObservationBuilder, observed_route
from sumo_bridge.planner import DEFAULT_PLAN_TIMEOUT_S, PlannerContext, braking_fallback, plan_points
from sumo_bridge.states import VehicleStates
from sumo_bridge.trajectory import Trajectory

from .lane_bound import bind_to_lanes, lane_path_of

VIEW_SHARE = 0.9  # take the vehicle over once it is this deep inside the observation radius


class Adversary:
    """An Agent for sumo_bridge.engine.ClosedLoop; it observes the ego through the run's one builder."""

    def __init__(self, session, lanemap: LaneMap, vehicle_id: str, ego_id: str, model: GuidedDiffusionPlanner,
                 context: PlannerContext, builder: ObservationBuilder, replan_every: int = 2,
                 plan_timeout: float = DEFAULT_PLAN_TIMEOUT_S, lane_bound: bool = False,
                 crossing: tuple[float, float] | None = None, hand_over_s: float = 0.0):
        self.session, self.lanemap, self.ego_id, self.model = session, lanemap, ego_id, model
        self.lane_bound = lane_bound  # its plans driven along its lane path (lane_bound.py)
        self.crossing = crossing  # an intersection adversary's conflict point with the ego's path (selection)
        self._lanes: tuple[int, ...] = ()  # that path, kept while the vehicle is on it
        self.hand_over_s = hand_over_s  # each new plan starts along the one in force and fades into it (stitch.hand_over)
        self._centres: tuple[int, Trajectory] | None = None  # (step, world box-centre plan) in force
        self.target = vehicle_id
        self.vehicle_id: str | None = None  # set once it drives
        self.route_lanes = np.asarray(context.route_lanes)
        self.dt, self.replan_every = context.dt, max(1, int(replan_every))
        self.builder, self.config = builder, model.observation_config
        self.events: list[dict] = []
        self.guard = PlannerGuard(plan_timeout, "adversary")
        try:
            self.guard.call(model.reset, context)
        except PlannerFault as err:  # it brakes in lane whenever it would plan
            self.events.append(self.guard.event(err, 0.0, "adversary", "reset"))
            self.guard.abandon(f"reset() failed: {err.error}")
        self.plans: dict[int, np.ndarray] = {}  # step -> [H, 3] world box-centre plan from t = 0
        self.plan_s = 0.0
        self.num_plans = 0
        self._tracked: ControlledVehicle | None = None
        self.released = False  # handed back to SUMO: for good
        self._released_step: int | None = None
        self._ref: Trajectory | None = None
        self._ref_step = 0

    # ---- Agent -----------------------------------------------------------------------------
    def overwrite(self, states: VehicleStates) -> None:
        if self._tracked is not None:
            self._tracked.write_into(states)

    def act(self, k: int, states: VehicleStates, history: AgentHistory) -> None:
        if self.released:
            return
        if self._tracked is None:
            if self.target not in states.ids:
                if k == 0:
                    self.events.append({"t": 0.0, "kind": "adversary_missing", "vehicle": self.target})
                return
            if not self._in_view(states):
                return  # SUMO drives it until the model, which sees VIEW_SHARE of its radius around the ego, can
            self._take_over(states, k)
        if self._tracked.external.gone:  # taken out of SUMO (ExternalVehicle.push): nothing left to drive
            self._tracked, self.released, self._released_step = None, True, k
            self.events.append({"t": round(k * self.dt, 3), "kind": "adversary_removed", "vehicle": self.vehicle_id,
                                "reason": "SUMO placed it on no lane"})
            return
        if self.vehicle_id not in states.ids:
            return
        if self._touches_ego(states):
            return self._release(k, "collided with the ego")
        if self._ego_past_crossing(states):
            return self._release(k, "the ego is past the crossing")
        if self._ref is None or k - self._ref_step >= self.replan_every:
            plan = self._plan(k, history)
            if plan is None:
                return self._release(k, "left the model's view of the ego")
            self._ref, self._ref_step = plan, k
        self._tracked.follow(self._ref, (k - self._ref_step) * self.dt)

    def close(self) -> None:
        self.guard.close()

    def extras(self, steps: int) -> dict[str, np.ndarray]:
        if not self.plans:
            return {}
        points = plan_points(self.dt)
        out = np.full((steps, points, 3), np.nan)
        last = None
        end = steps if self._released_step is None else min(steps, self._released_step)
        for k in range(end):  # the plan in force at every step until the release (re-made every replan_every steps)
            last = self.plans.get(k, last)
            if last is not None:
                n = min(len(last), points)
                out[k, :n] = last[:n]
        return {"adv_plan": out}

    # ---- internals -----------------------------------------------------------------------
    def _in_view(self, states: VehicleStates) -> bool:
        e, a = states.row(self.ego_id), states.row(self.target)
        dist = np.hypot(states.x[a] - states.x[e], states.y[a] - states.y[e])
        return bool(dist <= VIEW_SHARE * self.config.radius)

    def _touches_ego(self, states: VehicleStates) -> bool:
        if self.ego_id not in states.ids:
            return False
        rows = [states.row(self.ego_id), states.row(self.vehicle_id)]
        boxes = box_corners(states.x[rows], states.y[rows], states.heading[rows], states.length[rows], states.width[rows])
        return bool(boxes_overlap(boxes[:1], boxes[1:])[0, 0])

    def _ego_past_crossing(self, states: VehicleStates) -> bool:
        """The ego's rear is beyond the conflict point by half the adversary's length while the adversary has not
        reached it: the two can no longer meet there, and the adversary would cross the ego's axis for nothing.
        Measured at the nuPlan intersection: one the ego had passed crossed behind it 2.4 s later, still driven by
        the model, into the car on the lane beside the ego's. One that crossed in front of the ego is on its exit
        lane and drives on under the model."""
        if self.crossing is None or self.ego_id not in states.ids:
            return False
        rows = np.array([states.row(self.ego_id), states.row(self.vehicle_id)])
        h = states.heading[rows]
        ahead = into_frame(self.crossing[0], self.crossing[1], states.x[rows], states.y[rows], np.cos(h), np.sin(h))[0]
        return bool(ahead[0] < -0.5 * states.length[rows].sum() and ahead[1] > 0.0)

    def _release(self, k: int, reason: str) -> None:
        self._tracked.external.release(keep_speed=self._tracked.state.speed)
        self._tracked, self.released, self._released_step = None, True, k
        self.events.append({"t": round(k * self.dt, 3), "kind": "adversary_release", "vehicle": self.vehicle_id,
                            "reason": reason})

    def _take_over(self, states: VehicleStates, k: int) -> None:
        api, vid = self.session.api, self.target
        r = states.row(vid)
        params = params_for_size(float(states.length[r]), float(states.width[r]))
        route_id = f"adversary.{vid}"  # its own route id may be a flow's internal one that vehicle.add refuses
        api.route.add(route_id, list(api.vehicle.getRoute(vid)))
        ext = ExternalVehicle(api, vid, route_id, api.vehicle.getTypeID(vid), params, self.lanemap)
        ext.detach(vid)
        api.vehicle.setColor(vid, (220, 30, 30, 255))
        self._tracked = ControlledVehicle.take_over(ext, states, self.dt)
        self.vehicle_id = vid
        self.events.append({"t": round(k * self.dt, 3), "kind": "adversary_takeover", "vehicle": vid,
                            "speed": float(states.speed[r])})

    def _on_lanes(self, centres: Trajectory) -> Trajectory:
        """A world box-centre plan along the adversary's lane path; as sampled where it is on no lane."""
        self._lanes = lane_path_of(self.lanemap, float(centres.x[0]), float(centres.y[0]), float(centres.heading[0]),
                                   self._lanes)
        return bind_to_lanes(centres, self.lanemap, self._lanes) if self._lanes else centres

    def _plan(self, k: int, history: AgentHistory) -> Trajectory | None:
        """A rear-axle world-frame plan from row 1 of a guided joint sample around the ego (None: out of view)."""
        tic = time.perf_counter()
        tracked = self._tracked
        try:
            ego_col = history.column[self.ego_id]
            now = history.num_steps - 1
            xy = np.array([history.data["x"][now, ego_col], history.data["y"][now, ego_col]])
            route = observed_route(self.config, self.lanemap, xy, np.array([history.data["heading"][now, ego_col]]),
                                   self.route_lanes)
            obs = self.builder.build(history, self.ego_id, route, first=(self.vehicle_id,), config=self.config)
            if not obs.neighbor_ids or obs.neighbor_ids[0] != self.vehicle_id:
                return None
            x = self.guard.call(self.model.sample, obs)
            row = x[1]
            if not np.isfinite(row).all():
                raise FloatingPointError("the sample is not finite")
            cur = obs.neighbor_agents_past[0, -1]
            start = (float(cur[0]), float(cur[1]), float(np.arctan2(cur[3], cur[2])))
            centres = row_trajectory(stitch(row, cur, self.dt), start).to_world(*obs.origin)
            if self.lane_bound:
                centres = self._on_lanes(centres)
            if self._centres is not None:
                centres = hand_over(centres, self._centres[1], (k - self._centres[0]) * self.dt, self.hand_over_s)
            self._centres = (k, centres)
            self.plans[k] = np.stack([centres.x, centres.y, centres.heading], -1)  # RunLog plan layout
            plan = centers_to_rear_axle(centres, tracked.params)
        except Exception as err:  # never stop the run: brake in lane and record why (once, if abandoned)
            event = self.guard.event(err, k * self.dt, "adversary")
            if event is not None:
                self.events.append(event)
            st = tracked.state
            plan = braking_fallback(st.speed, dt=self.dt).to_world(st.x, st.y, st.heading)
        self.plan_s += time.perf_counter() - tic
        self.num_plans += 1
        return plan
