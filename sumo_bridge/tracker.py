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
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.linalg import solve_discrete_are

from .kinematics import BicycleState, bicycle_step, clip_inputs
from .trajectory import Trajectory
from .vehicle import VehicleParams

_GAIN_SPEED_STEP = 0.5  # m/s between precomputed lateral gains
_GAIN_SPEED_MAX = 60.0  # m/s; faster vehicles use the last gain


def _wrap(a):
    """Angle(s) to [-pi, pi)."""
    return (a + np.pi) % (2.0 * np.pi) - np.pi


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
    """(speeds [S], gains [S, 3]) of the infinite-horizon discrete LQR u = -K z, one per grid speed.

    The weights q = (offset, lateral velocity, lateral acceleration) and r_jerk are in physical units:
    at speed v the state [e_y, e_h, d_delta] is [e_y, v_y / v, a_y L / v^2] and u = j L / v^2, and in
    (e_y, v_y, a_y, j) the model is a triple integrator whatever the speed. So the closed loop settles in
    about the same time, with the same lateral acceleration, at 5 and at 35 m/s; fixed weights on the
    angles make it sluggish in town and harsh on the highway. `r_steer_rate` keeps the problem well
    posed at low speed, where any lateral jerk needs a huge steering rate. Cached because every external
    vehicle of a run shares its parameters; below `min_speed` steering barely moves the lateral states and
    the Riccati equation loses stabilisability.
    """
    speeds = np.arange(min_speed, _GAIN_SPEED_MAX + 0.5 * _GAIN_SPEED_STEP, _GAIN_SPEED_STEP)
    gains = np.empty((len(speeds), 3))
    for i, v in enumerate(speeds):
        g = v * v / wheelbase  # lateral acceleration per rad of steering
        qm = np.diag([q[0], q[1] * v * v, q[2] * g * g])
        rm = np.array([[r_jerk * g * g + r_steer_rate]])
        a, b = _lateral_model(float(v), wheelbase, dt)
        p = solve_discrete_are(a, b, qm, rm)
        gains[i] = np.linalg.solve(rm + b.T @ p @ b, b.T @ p @ a)[0]
    return speeds, gains


def speed_gain(dt: float, q: float, r: float) -> float:
    """Gain k of the scalar discrete LQR on x+ = x + dt u (speed error, accel input): u = -k x.

    The Riccati equation is a quadratic here: P^2 dt^2 = q r + q P dt^2.
    """
    p = (q * dt * dt + math.sqrt((q * dt * dt) ** 2 + 4.0 * q * r * dt * dt)) / (2.0 * dt * dt)
    return p * dt / (r + p * dt * dt)


def fit_speed(t: np.ndarray, progress: np.ndarray, horizon: float) -> tuple[float, float]:
    """(speed, acceleration) at t = 0 from a least-squares quadratic of progress over t in [.., horizon].

    Differencing points to get speed divides their noise by dt (2 cm of planner jitter is 0.3 m/s, and
    its difference a 3 m/s^2 feed-forward); a fit over about a second averages it out, and is exact for
    the constant-acceleration pieces plans are made of. Two points (or two inside the horizon) get a line.
    """
    n = max(int(np.searchsorted(t, horizon, side="right")), 2)
    tau, prog = t[:n], progress[:n]
    if n == 2:
        v = (prog[1] - prog[0]) / (tau[1] - tau[0])
        return float(v), 0.0
    m = np.stack((np.ones(n), tau, 0.5 * tau * tau), axis=1)
    coef = np.linalg.lstsq(m, prog, rcond=None)[0]
    return float(coef[1]), float(coef[2])


@dataclass
class _Reference:
    """A trajectory preprocessed for one control call: arc length, speed and curvature profiles."""

    px: np.ndarray  # [N] points
    py: np.ndarray
    heading: np.ndarray  # [N] unwrapped
    s: np.ndarray  # [N] strictly increasing arc length
    speed: float  # reference speed now (>= 0)
    accel: float  # reference acceleration now (feed-forward)


class LQRTracker:
    """Two-stage LQR tracker of a world-frame rear-axle trajectory, stateless between calls.

    Weights: `q_speed` / `r_accel` for the speed loop; `q_lateral` (lateral error, heading error, steering
    deviation) / `r_steer_rate` for the lateral loop. Defaults are tuned for 10 Hz replanning at highway
    and urban speeds with a closed-loop lateral settling time of about 2 to 3 s at 25 m/s.
    """

    def __init__(
        self,
        params: VehicleParams,
        dt: float = 0.1,
        q_speed: float = 4.0,
        r_accel: float = 1.0,
        q_lateral: tuple[float, float, float] = (1.0, 1.0, 0.0),
        r_lateral_jerk: float = 1.0,
        r_steer_rate: float = 1.0,
        min_gain_speed: float = 1.0,
        stop_speed: float = 0.2,
        stop_decel: float = 0.3,
        curvature_window: float = 2.0,
        curvature_window_time: float = 0.5,
        speed_fit_horizon: float = 1.0,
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
        self._k0, self._k1, self._k2 = (np.ascontiguousarray(self._gains[:, i]) for i in range(3))
        self.min_gain_speed = min_gain_speed
        self.stop_speed = stop_speed
        self.stop_decel = stop_decel
        self.curvature_window = curvature_window
        self.curvature_window_time = curvature_window_time
        self.speed_fit_horizon = speed_fit_horizon
        self._max_kappa = math.tan(params.max_steer) / params.wheelbase

    # ------------------------------------------------------------------ reference
    def _prepare(self, ref: Trajectory) -> _Reference:
        """Arc length, segment curvature and a speed profile from the trajectory's points.

        Speed comes from the point spacing projected on the heading, clipped at 0, so jitter of a stopped
        plan neither reads as motion nor as reversing. Curvature divides heading change by a floored
        spacing: tiny steps of a stopping plan would otherwise turn heading noise into full steering.
        """
        if ref.frame != "world":
            raise ValueError("LQRTracker needs a world-frame trajectory (use Trajectory.to_world)")
        px, py = np.asarray(ref.x, float), np.asarray(ref.y, float)
        t = np.asarray(ref.t, float)
        heading = np.unwrap(np.asarray(ref.heading, float))
        dx, dy = np.diff(px), np.diff(py)
        ds = np.hypot(dx, dy)
        s = np.concatenate(([0.0], np.cumsum(np.maximum(ds, 1e-6))))
        if ref.speed is not None:
            v0, v1 = np.interp((0.0, self.dt), t, np.asarray(ref.speed, float))
            speed, accel = float(v0), float((v1 - v0) / self.dt)
        else:
            # Progress along the heading, not |ds|: jitter of a stopped plan must average out, not add up.
            h_mid = heading[:-1] + 0.5 * np.diff(heading)
            progress = np.concatenate(([0.0], np.cumsum(dx * np.cos(h_mid) + dy * np.sin(h_mid))))
            speed, accel = fit_speed(t, progress, self.speed_fit_horizon)
        return _Reference(px, py, heading, s, max(speed, 0.0), accel)

    @staticmethod
    def _project(ref: _Reference, x: float, y: float) -> tuple[float, float, float, float]:
        """Nearest point of the polyline to (x, y): (arc length, point x, point y, heading there)."""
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
        half = 0.5 * max(self.curvature_window, self.curvature_window_time * v)
        s_end = float(ref.s[-1])
        s0 = np.array((s, s + v * self.dt))
        lo, hi = np.maximum(s0 - half, 0.0), np.minimum(s0 + half, s_end)
        h = np.interp(np.concatenate((lo, hi)), ref.s, ref.heading)
        base = hi - lo
        kappa = np.where(base > 1e-3, (h[2:] - h[:2]) / np.maximum(base, 1e-3), 0.0)
        kappa = np.clip(kappa, -self._max_kappa, self._max_kappa)
        return float(kappa[0]), float(kappa[1])

    # ------------------------------------------------------------------ control
    def _longitudinal(self, state: BicycleState, ref: _Reference) -> float:
        """Speed LQR + feed-forward; inside a stop, a decaying brake that ends at exactly 0 m/s."""
        v_now, v_next = ref.speed, ref.speed + ref.accel * self.dt
        v = state.speed
        if v_now <= self.stop_speed and v_next <= self.stop_speed and v <= self.stop_speed + 0.5:
            # Braking proportional to speed plus a small constant, capped at what stops within this step: no
            # creeping, no overshoot into reverse, and zero command once stopped (no accel/brake chatter).
            return -min(self.k_speed * v + self.stop_decel, v / self.dt)
        accel = ref.accel + self.k_speed * (v_now - v)
        return max(accel, -v / self.dt)  # the braking that just stops: report what the plant will do

    def _lateral(self, state: BicycleState, ref: _Reference) -> float:
        """Steering rate from LQR on [e_y, e_h, c (delta - delta_ff)] about the reference curvature.

        The linearised heading dynamics are e_h' = v c / L (delta - delta_ff) with c = 1 / cos^2(delta_ff);
        scaling the steering state and input by c gives the nominal model the gains were solved for, so the
        closed loop keeps its designed poles on tight curves.
        """
        p = self.params
        s, cx, cy, h_ref = self._project(ref, state.x, state.y)
        ch, sh = math.cos(h_ref), math.sin(h_ref)
        e_y = -sh * (state.x - cx) + ch * (state.y - cy)
        e_h = float(_wrap(state.heading - h_ref))

        v = state.speed
        kappa_now, kappa_next = self._curvature(ref, s, v)
        delta_ff = math.atan(p.wheelbase * kappa_now)
        delta_ff_next = math.atan(p.wheelbase * kappa_next)
        c = 1.0 / math.cos(delta_ff) ** 2

        vg = max(v, self.min_gain_speed)
        k0 = float(np.interp(vg, self._gain_speeds, self._k0))
        k1 = float(np.interp(vg, self._gain_speeds, self._k1))
        k2 = float(np.interp(vg, self._gain_speeds, self._k2))
        fade = min(1.0, v / self.min_gain_speed)  # near standstill, steering cannot reduce pose errors
        feedback = -(fade * (k0 * e_y + k1 * e_h) + k2 * c * (state.steer - delta_ff)) / c
        return (delta_ff_next - delta_ff) / self.dt + feedback

    def control(self, state: BicycleState, ref: Trajectory) -> tuple[float, float]:
        """(accel, steer_rate) for the next `dt`, clipped to the vehicle's limits.

        `ref` is a world-frame rear-axle trajectory whose times count from now (t[0] ~ 0); any length >= 2.
        Profiles are held constant beyond its ends, so a short plan reads as "keep this speed and curvature".
        """
        r = self._prepare(ref)
        accel, steer_rate = clip_inputs(self._longitudinal(state, r), self._lateral(state, r), self.params)
        p = self.params
        # Keep the command what the plant executes: the steering angle saturates at +-max_steer.
        lo, hi = (-p.max_steer - state.steer) / self.dt, (p.max_steer - state.steer) / self.dt
        return accel, min(max(steer_rate, lo), hi)


def track_step(
    tracker: LQRTracker, state: BicycleState, ref: Trajectory, params: VehicleParams, dt: float
) -> BicycleState:
    """One closed-loop step: the tracker's command applied to the bicycle model for `dt`.

    `ref` must count time from `state`'s instant; when a plan is reused across steps, shift its `t` back.
    """
    accel, steer_rate = tracker.control(state, ref)
    return bicycle_step(state, accel, steer_rate, dt, params)
