"""LQR trajectory tracker: turns a planner's rear-axle trajectory into (accel, steer_rate) for the bicycle model.

Two decoupled stages, as in nuPlan's controller:
- longitudinal: the speed error, a pure integrator in discrete time, with the reference acceleration as
  feed-forward, so a feasible speed profile is followed without lag;
- lateral: [lateral error, heading error, steering deviation] with the steering rate as input, linearised
  about the reference curvature (feed-forward steering atan(wheelbase * kappa) and its rate).
The lateral model depends on speed only, so its LQR gains are solved once per (vehicle, dt, weights) on a
speed grid and interpolated; a call is then a few dozen small numpy operations.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
from scipy.linalg import solve_discrete_are

from .frames import rotate_into
from .kinematics import BicycleState, clip_inputs
from .trajectory import Trajectory
from .vehicle import VehicleParams

# Speeds (m/s) of the precomputed lateral gains. Gains in physical units only vary where the steering-rate
# weight matters (low speed), so the grid is dense there; faster than the last, the last gain is used.
_GAIN_SPEEDS = (0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.5, 8.0, 10.0, 13.0, 16.0, 20.0, 30.0, 45.0, 60.0)


def _wrap(a: float) -> float:
    """Angle to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _lateral_model(speed: float, wheelbase: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of e_y' = v e_h, e_h' = (v / L) d_delta, d_delta' = u.

    The continuous matrix is nilpotent, so the series exp(A dt) = I + A dt + A^2 dt^2 / 2 is exact; using
    it instead of Euler keeps the gains right at high speed where v * dt is large.
    """
    b = speed / wheelbase
    a = np.array([[1.0, speed * dt, 0.5 * speed * b * dt * dt], [0.0, 1.0, b * dt], [0.0, 0.0, 1.0]])
    bu = np.array([[speed * b * dt**3 / 6.0], [b * dt * dt / 2.0], [dt]])
    return a, bu


@lru_cache(maxsize=32)
def lateral_gain_table(
    wheelbase: float, dt: float, q: tuple[float, float, float], r_jerk: float, r_steer_rate: float, min_speed: float
) -> tuple[np.ndarray, np.ndarray]:
    """(speeds [S], physical gains [S, 3]) of the infinite-horizon discrete lateral LQR.

    At speed v the state [e_y, e_h, d_delta] is, in physical units, [e_y, v_y, a_y] = [e_y, v e_h,
    g d_delta] with g = v^2 / L, and the input is the lateral jerk j = g u. In those units the model is a
    triple integrator whatever the speed, so weights q = (offset, lateral velocity, lateral acceleration)
    and r_jerk there give a closed loop that settles in the same time with the same lateral acceleration
    at 5 and at 35 m/s (fixed weights on the angles make it sluggish in town and harsh on the highway),
    and gains j = -K_phys [e_y, v_y, a_y] that are constant except where `r_steer_rate` (which keeps the
    problem well posed when any lateral jerk needs a huge steering rate) bites, at low speed. That is
    why a coarse grid interpolates well. Cached: every external vehicle of a run shares its parameters.
    Below `min_speed` steering barely moves the lateral states and the Riccati equation degenerates.
    """
    speeds = np.array([v for v in _GAIN_SPEEDS if v >= min_speed] or [min_speed])
    gains = np.empty((len(speeds), 3))
    for i, v in enumerate(speeds):
        g = v * v / wheelbase
        qm = np.diag([q[0], q[1] * v * v, q[2] * g * g])
        rm = np.array([[r_jerk * g * g + r_steer_rate]])
        a, b = _lateral_model(float(v), wheelbase, dt)
        p = solve_discrete_are(a, b, qm, rm)
        k = np.linalg.solve(rm + b.T @ p @ b, b.T @ p @ a)[0]  # u = -k [e_y, e_h, d_delta]
        gains[i] = k * g / np.array([1.0, v, g])  # j = g u = -k_phys [e_y, v_y, a_y]
    return speeds, gains


def speed_gain(dt: float, q: float, r: float) -> float:
    """Gain k of the scalar discrete LQR on x+ = x + dt u (speed error, accel input): u = -k x.

    The Riccati equation is a quadratic here: P^2 dt^2 = q r + q P dt^2.
    """
    p = (q * dt * dt + math.sqrt((q * dt * dt) ** 2 + 4.0 * q * r * dt * dt)) / (2.0 * dt * dt)
    return p * dt / (r + p * dt * dt)


def _window(t: np.ndarray, horizon: float) -> int:
    """How many leading points lie within the fit horizon (at least 2)."""
    return max(int(np.searchsorted(t, horizon, side="right")), 2)


def fit_speed(t: np.ndarray, progress: np.ndarray, horizon: float) -> tuple[float, float]:
    """(speed, acceleration) at t = 0 from a least-squares quadratic of progress over t <= horizon.

    Differencing points to get speed divides their noise by dt (2 cm of planner jitter is 0.3 m/s, and
    its difference a 3 m/s^2 feed-forward); a fit over about a second averages it out, and is exact for
    the constant-acceleration pieces plans are made of. Two points (or two inside the horizon) get a line.
    """
    n = _window(t, horizon)
    if n == 2:
        return float((progress[1] - progress[0]) / (t[1] - t[0])), 0.0
    tau = t[:n]
    m = np.stack((np.ones(n), tau, 0.5 * tau * tau), axis=1)
    coef = np.linalg.solve(m.T @ m, m.T @ progress[:n])
    return float(coef[1]), float(coef[2])


def fit_line(t: np.ndarray, value: np.ndarray, horizon: float) -> tuple[float, float]:
    """(value at t = 0, slope) of a least-squares line over t <= horizon.

    For a given speed profile it smooths speed and acceleration; for progress its slope is the mean speed
    over the horizon, the noise-robust quantity that tells a stopped plan from one starting off.
    """
    n = _window(t, horizon)
    tau, val = t[:n], value[:n]
    tm, vm = float(tau.mean()), float(val.mean())
    slope = float(np.dot(tau - tm, val - vm) / np.dot(tau - tm, tau - tm))
    return vm - slope * tm, slope


@dataclass
class _Reference:
    """A trajectory preprocessed for one control call: the path by arc length, the speed at now."""

    px: np.ndarray  # [N] points
    py: np.ndarray
    heading: np.ndarray  # [N] unwrapped
    s: np.ndarray  # [N] strictly increasing arc length
    speed: float  # reference speed now (>= 0)
    accel: float  # reference acceleration now (feed-forward)
    mean_speed: float  # over the fit horizon


class LQRTracker:
    """Two-stage LQR tracker of a world-frame rear-axle trajectory; holds gains only, no state between calls.

    Weights: `q_speed` (per (m/s)^2) / `r_accel` (per (m/s^2)^2) for the speed loop, a time constant of
    about 0.55 s with the defaults. Lateral: `q_lateral` = (offset m, lateral velocity m/s, lateral
    acceleration m/s^2) and `r_lateral_jerk` (m/s^3), in physical units so the behaviour is the same at
    every speed (see `lateral_gain_table`): with the defaults an offset decays in about 3 s with no
    overshoot, at 5 and at 30 m/s; `r_steer_rate` (rad/s) only matters below about 2 m/s.
    Other knobs: the stop logic (`stop_speed`, `stop_decel`), the curvature window and the speed fit.
    """

    def __init__(
        self,
        params: VehicleParams,
        dt: float = 0.1,
        q_speed: float = 4.0,
        r_accel: float = 1.0,
        q_lateral: tuple[float, float, float] = (10.0, 4.0, 10.0),
        r_lateral_jerk: float = 1.0,
        r_steer_rate: float = 1.0,
        min_gain_speed: float = 1.0,
        stop_speed: float = 0.2,
        stop_decel: float = 0.3,
        curvature_window: float = 2.0,
        curvature_window_time: float = 0.5,
        speed_fit_horizon: float = 1.0,
        max_lat_accel: float = 4.0,
        curve_decel: float = 2.0,
        curve_lookahead_s: float = 3.0,
    ):
        self.params = params
        self.dt = dt
        self.k_speed = speed_gain(dt, q_speed, r_accel)
        self._gain_speeds, self._gains = lateral_gain_table(
            params.wheelbase,
            dt,
            tuple(float(w) for w in q_lateral),
            float(r_lateral_jerk),
            float(r_steer_rate),
            float(min_gain_speed),
        )
        self._k_phys = [np.ascontiguousarray(self._gains[:, i]) for i in range(3)]
        self.min_gain_speed = min_gain_speed
        self.stop_speed = stop_speed
        self.stop_decel = stop_decel
        self.curvature_window = curvature_window
        self.curvature_window_time = curvature_window_time
        self.speed_fit_horizon = speed_fit_horizon
        self.max_lat_accel, self.curve_decel, self.curve_lookahead_s = max_lat_accel, curve_decel, curve_lookahead_s
        self._max_kappa = math.tan(params.max_steer) / params.wheelbase

    # ------------------------------------------------------------------ reference
    def _prepare(self, ref: Trajectory) -> _Reference:
        """Arc length of the points and the reference speed and acceleration now.

        The trajectory's own `speed` is used when it has one; otherwise progress along the heading (not
        |ds|, so that jitter of a stopped plan averages out instead of adding up) is fitted over
        `speed_fit_horizon`. The speed is clipped at 0: the model does not reverse.
        """
        if ref.frame != "world":
            raise ValueError("LQRTracker needs a world-frame trajectory (use Trajectory.to_world)")
        px, py = np.asarray(ref.x, float), np.asarray(ref.y, float)
        t = np.asarray(ref.t, float)
        heading = np.unwrap(np.asarray(ref.heading, float))
        dx, dy = np.diff(px), np.diff(py)
        ds = np.hypot(dx, dy)
        s = np.concatenate(([0.0], np.cumsum(np.maximum(ds, 1e-6))))
        horizon = self.speed_fit_horizon
        if ref.speed is not None:
            given = np.asarray(ref.speed, float)
            speed, accel = fit_line(t, given, horizon)
            mean_speed = float(np.mean(given[: _window(t, horizon)]))
        else:
            h_mid = heading[:-1] + 0.5 * np.diff(heading)
            progress = np.concatenate(([0.0], np.cumsum(dx * np.cos(h_mid) + dy * np.sin(h_mid))))
            speed, accel = fit_speed(t, progress, horizon)
            mean_speed = fit_line(t, progress, horizon)[1]
        return _Reference(px, py, heading, s, max(speed, 0.0), accel, mean_speed)

    @staticmethod
    def _project(ref: _Reference, x: float, y: float) -> tuple[float, float, float, float]:
        """Nearest point of the polyline to (x, y): (arc length, point x, point y, heading there).

        Nearest rather than "the point at now": a vehicle that lags or leads its plan along the path then
        reads no false lateral or heading error on a bend (the speed loop is what handles timing).
        """
        x0, y0 = ref.px[:-1], ref.py[:-1]
        sx, sy = ref.px[1:] - x0, ref.py[1:] - y0
        l2 = sx * sx + sy * sy
        tau = np.clip(((x - x0) * sx + (y - y0) * sy) / np.maximum(l2, 1e-12), 0.0, 1.0)
        cx, cy = x0 + tau * sx, y0 + tau * sy
        i = int(np.argmin((cx - x) ** 2 + (cy - y) ** 2))
        ti = float(tau[i])
        s = float(ref.s[i] + ti * (ref.s[i + 1] - ref.s[i]))
        h = float(ref.heading[i] + ti * (ref.heading[i + 1] - ref.heading[i]))
        return s, float(cx[i]), float(cy[i]), h

    def _curvature(self, ref: _Reference, s: float, v: float) -> tuple[float, float]:
        """Reference curvature at arc length s and one step ahead, as heading change over a centred window.

        Per-segment curvature divides heading noise by the point spacing, which is centimetres at low speed;
        a window of at least `curvature_window` metres (and `curvature_window_time` seconds of travel) keeps
        the feed-forward steering smooth, and being centred it adds no lag.
        """
        kappa = self._curvatures(ref, np.array((s, s + v * self.dt)), v)
        return float(kappa[0]), float(kappa[1])

    def _curvatures(self, ref: _Reference, s0: np.ndarray, v: float) -> np.ndarray:
        """_curvature's windowed curvature at each arc length of s0 [K]."""
        half = 0.5 * max(self.curvature_window, self.curvature_window_time * v)
        s_end = float(ref.s[-1])
        lo, hi = np.maximum(s0 - half, 0.0), np.minimum(s0 + half, s_end)
        h = np.interp(np.concatenate((lo, hi)), ref.s, ref.heading)
        base = hi - lo
        n = len(s0)
        kappa = np.where(base > 1e-3, (h[n:] - h[:n]) / np.maximum(base, 1e-3), 0.0)
        return np.clip(kappa, -self._max_kappa, self._max_kappa)

    def curve_speed(self, ref: _Reference, s: float, v: float) -> float:
        """The fastest speed now from which the path ahead (curve_lookahead_s of travel) can be driven within
        max_lat_accel, braking at curve_decel before its bends: min over d of sqrt(a_lat / |kappa(s + d)| + 2 b d).

        A plan that asks for a tight turn at speed (a guided adversary sped up through a junction turn took it
        at 7-8 m/s on full lock: 10 m/s^2 sideways, beyond any tyre) is driven at the speed the turn allows;
        where no bend is that tight, the cap lies above the plan's speed and changes nothing."""
        reach = max(v, ref.speed, 1.0) * self.curve_lookahead_s
        d = np.linspace(0.0, reach, 16)
        kappa = np.abs(self._curvatures(ref, s + d, v))
        return float(np.min(np.sqrt(self.max_lat_accel / np.maximum(kappa, 1e-9) + 2.0 * self.curve_decel * d)))

    # ------------------------------------------------------------------ control
    def _longitudinal(self, state: BicycleState, ref: _Reference) -> float:
        """Speed LQR plus the reference acceleration as feed-forward; a dedicated law once the plan stops.

        The plan counts as stopping when its mean speed over the fit horizon is below stop_speed / 2 and
        its speed now below 2 stop_speed: the mean is what survives a stopped plan's jitter, and it tells
        a plan starting off from rest (0.25 m/s mean at 0.5 m/s^2) from a stop. Then the brake is
        proportional to speed plus `stop_decel`, capped at what stops within this step: the vehicle reaches
        exactly 0 m/s instead of creeping towards it, never reverses, and once stopped the command is 0, so
        there is no accelerate/brake chatter on the jitter of a stopped plan.
        """
        v = state.speed
        if ref.mean_speed <= 0.5 * self.stop_speed and ref.speed <= 2.0 * self.stop_speed:
            return -min(self.k_speed * v + self.stop_decel, v / self.dt)
        accel = ref.accel + self.k_speed * (ref.speed - v)
        return max(accel, -v / self.dt)  # at most the braking that just stops: report what the plant does

    def _lateral(self, state: BicycleState, ref: _Reference, near: tuple[float, float, float, float]) -> float:
        """Steering rate from LQR on [e_y, e_h, c (delta - delta_ff)] about the reference curvature.

        The linearised heading dynamics are e_h' = v c / L (delta - delta_ff) with c = 1 / cos^2(delta_ff);
        scaling the steering state and input by c gives the nominal model the gains were solved for, so the
        closed loop keeps its designed poles on tight curves.
        """
        p = self.params
        s, cx, cy, h_ref = near  # _project(ref, state.x, state.y)
        ch, sh = math.cos(h_ref), math.sin(h_ref)
        along, e_y = rotate_into(state.x - cx, state.y - cy, ch, sh)  # the vehicle in the reference point's frame
        v = state.speed
        kappa_now, kappa_next = self._curvature(ref, s, v)
        if (s <= 0.0 and along < 0.0) or (s >= ref.s[-1] and along > 0.0):
            # Behind the first point (a plan starting a step ahead, a vehicle lagging its plan) or past the
            # last: continue the path as an arc of the edge curvature. A straight continuation would read
            # a heading error of kappa * distance on a bend, and the loop would settle on that bias.
            h_ref += kappa_now * along
            e_y -= 0.5 * kappa_now * along * along
        e_h = _wrap(state.heading - h_ref)

        delta_ff = math.atan(p.wheelbase * kappa_now)
        delta_ff_next = math.atan(p.wheelbase * kappa_next)
        c = 1.0 / math.cos(delta_ff) ** 2

        vg = max(v, self.min_gain_speed)
        g = vg * vg / p.wheelbase
        k0, k1, k2 = (float(np.interp(vg, self._gain_speeds, k)) for k in self._k_phys)
        fade = min(1.0, v / self.min_gain_speed)  # near standstill, steering cannot reduce pose errors
        jerk = -(fade * (k0 * e_y + k1 * vg * e_h) + k2 * g * c * (state.steer - delta_ff))
        feedback = jerk / (g * c)
        return (delta_ff_next - delta_ff) / self.dt + feedback

    def control(self, state: BicycleState, ref: Trajectory) -> tuple[float, float]:
        """(accel, steer_rate) for the next `dt`, clipped to the vehicle's limits.

        `ref` is a world-frame rear-axle trajectory whose times count from now (t[0] ~ 0); any length >= 2.
        Beyond its ends the path continues as an arc of the edge curvature and the speed follows the fitted
        line, so a short plan reads as "keep this speed and curvature". Raises ValueError for an ego-frame
        plan: the tracker cannot know the pose it was planned from.
        """
        r = self._prepare(ref)
        near = self._project(r, state.x, state.y)
        cap = self.curve_speed(r, near[0], state.speed)
        if cap < r.speed:
            r = replace(r, speed=cap, accel=min(r.accel, 0.0))
        accel, steer_rate = clip_inputs(self._longitudinal(state, r), self._lateral(state, r, near), self.params)
        p = self.params
        # Keep the command what the plant executes: the steering angle saturates at +-max_steer.
        lo, hi = (-p.max_steer - state.steer) / self.dt, (p.max_steer - state.steer) / self.dt
        return accel, min(max(steer_rate, lo), hi)


def _interp_rows(q: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """np.interp row by row: q [P, Q] on increasing xp [P, M] with values fp [P, M] (clamped at the ends).
    One searchsorted over the rows laid end to end (each shifted past the one before)."""
    P, m = xp.shape
    lo, hi = xp[:, :1], xp[:, -1:]
    qc = np.clip(q, lo, hi)
    shift = np.arange(P)[:, None] * (float(np.max(hi - xp.min())) + 1.0)
    j = np.searchsorted((xp + shift).ravel(), (qc + shift).ravel(), side="right").reshape(q.shape) - 1
    j = np.clip(j - np.arange(P)[:, None] * m, 0, m - 2)
    x0, x1 = np.take_along_axis(xp, j, 1), np.take_along_axis(xp, j + 1, 1)
    f0, f1 = np.take_along_axis(fp, j, 1), np.take_along_axis(fp, j + 1, 1)
    out = (f1 - f0) / (x1 - x0) * (qc - x0) + f0
    return np.where(q <= lo, fp[:, :1], np.where(q >= hi, fp[:, -1:], out))


class BatchTracking:
    """`LQRTracker.control` for P vehicles of one type on P references of one time grid at once: the same law,
    step for step (tests/test_tracker.py holds the two together), in arrays. A planner that simulates many
    proposals with the ego's own controller (pdm-closed) calls this instead of P scalar calls.
    References carry their speed profile (`Trajectory.speed`)."""

    def __init__(self, tracker: LQRTracker):
        self.tr = tracker

    def _curvatures(self, s: np.ndarray, heading: np.ndarray, s0: np.ndarray, v: np.ndarray) -> np.ndarray:
        tr = self.tr
        half = 0.5 * np.maximum(tr.curvature_window, tr.curvature_window_time * v)[:, None]
        lo, hi = np.maximum(s0 - half, 0.0), np.minimum(s0 + half, s[:, -1:])
        h = _interp_rows(np.concatenate([lo, hi], axis=1), s, heading)
        q = s0.shape[1]
        base = hi - lo
        kappa = np.where(base > 1e-3, (h[:, q:] - h[:, :q]) / np.maximum(base, 1e-3), 0.0)
        return np.clip(kappa, -tr._max_kappa, tr._max_kappa)

    def control(self, x, y, heading, speed, steer, t: np.ndarray, rx: np.ndarray, ry: np.ndarray,
                rheading: np.ndarray, rspeed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(accel [P], steer_rate [P]) for states [P] and world-frame rear-axle references [P, M] at times t [M]."""
        tr, p = self.tr, self.tr.params
        P = len(x)
        rows = np.arange(P)
        # the reference (LQRTracker._prepare, given speed)
        rh = np.unwrap(rheading, axis=1)
        dx, dy = np.diff(rx, axis=1), np.diff(ry, axis=1)
        s = np.concatenate([np.zeros((P, 1)), np.cumsum(np.maximum(np.hypot(dx, dy), 1e-6), axis=1)], axis=1)
        n = _window(t, tr.speed_fit_horizon)
        tau, val = t[:n], rspeed[:, :n]
        tm, vm = float(tau.mean()), val.mean(1)
        slope = ((val - vm[:, None]) @ (tau - tm)) / float(np.dot(tau - tm, tau - tm))
        ref_speed, ref_accel, mean_speed = np.maximum(vm - slope * tm, 0.0), slope, vm
        # the nearest point (LQRTracker._project)
        x0, y0 = rx[:, :-1], ry[:, :-1]
        sx, sy = rx[:, 1:] - x0, ry[:, 1:] - y0
        l2 = sx * sx + sy * sy
        u = np.clip(((x[:, None] - x0) * sx + (y[:, None] - y0) * sy) / np.maximum(l2, 1e-12), 0.0, 1.0)
        cx, cy = x0 + u * sx, y0 + u * sy
        i = np.argmin((cx - x[:, None]) ** 2 + (cy - y[:, None]) ** 2, axis=1)
        ti = u[rows, i]
        s_near = s[rows, i] + ti * (s[rows, i + 1] - s[rows, i])
        h_ref = rh[rows, i] + ti * (rh[rows, i + 1] - rh[rows, i])
        cx, cy = cx[rows, i], cy[rows, i]
        # the bend ahead caps the speed (LQRTracker.curve_speed)
        # (the curvatures ahead and those the lateral loop reads, now and a step on, in one lookup)
        reach = np.maximum(np.maximum(speed, ref_speed), 1.0) * tr.curve_lookahead_s
        d = reach[:, None] * np.linspace(0.0, 1.0, 16)[None]
        kappas = self._curvatures(s, rh, np.concatenate([s_near[:, None] + d, s_near[:, None],
                                                         (s_near + speed * tr.dt)[:, None]], axis=1), speed)
        kappa = np.abs(kappas[:, :16])
        cap = np.min(np.sqrt(tr.max_lat_accel / np.maximum(kappa, 1e-9) + 2.0 * tr.curve_decel * d), axis=1)
        capped = cap < ref_speed
        ref_speed, ref_accel = np.where(capped, cap, ref_speed), np.where(capped, np.minimum(ref_accel, 0.0), ref_accel)
        # longitudinal (LQRTracker._longitudinal)
        v = speed
        stopping = (mean_speed <= 0.5 * tr.stop_speed) & (ref_speed <= 2.0 * tr.stop_speed)
        accel = np.where(stopping, -np.minimum(tr.k_speed * v + tr.stop_decel, v / tr.dt),
                         np.maximum(ref_accel + tr.k_speed * (ref_speed - v), -v / tr.dt))
        # lateral (LQRTracker._lateral)
        ch, sh = np.cos(h_ref), np.sin(h_ref)
        along, e_y = rotate_into(x - cx, y - cy, ch, sh)
        kappa_now, kappa_next = kappas[:, 16], kappas[:, 17]
        beyond = ((s_near <= 0.0) & (along < 0.0)) | ((s_near >= s[:, -1]) & (along > 0.0))
        h_ref = np.where(beyond, h_ref + kappa_now * along, h_ref)
        e_y = np.where(beyond, e_y - 0.5 * kappa_now * along * along, e_y)
        e_h = (heading - h_ref + math.pi) % (2.0 * math.pi) - math.pi
        delta_ff, delta_ff_next = np.arctan(p.wheelbase * kappa_now), np.arctan(p.wheelbase * kappa_next)
        c = 1.0 / np.cos(delta_ff) ** 2
        vg = np.maximum(v, tr.min_gain_speed)
        g = vg * vg / p.wheelbase
        k0, k1, k2 = (np.interp(vg, tr._gain_speeds, k) for k in tr._k_phys)
        fade = np.minimum(1.0, v / tr.min_gain_speed)
        jerk = -(fade * (k0 * e_y + k1 * vg * e_h) + k2 * g * c * (steer - delta_ff))
        rate = (delta_ff_next - delta_ff) / tr.dt + jerk / (g * c)
        accel = np.clip(accel, -p.max_decel, p.max_accel)
        rate = np.clip(rate, -p.max_steer_rate, p.max_steer_rate)
        lo, hi = (-p.max_steer - steer) / tr.dt, (p.max_steer - steer) / tr.dt
        return accel, np.minimum(np.maximum(rate, lo), hi)
