"""Red-light crossings: the ego's front bumper passes a stop line while the light of the connection it
takes is red. nuPlan's score has no such metric; this one is reported beside it and never enters it.

A stop line is the end of a signalised connection's approach lane (networks.signals). A crossing is
the first frame the ego's front is past that end, having been on the approach lane the frame before;
where the lane has several signalised connections (left, straight, right), the one taken is the via
lane the next second of the ego's front fits best. The light is read in the run log's `signal_state`
at the crossing frame (amber is allowed; SUMO's red-amber and stop-then-go count as red).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from networks.signals import RED, STATE_NAMES
from sumo_bridge.runlog import RunLog

from ._common import ToDict, ego_valid

FIT_FRAMES = 10  # frames after the crossing that choose among an approach lane's connections


@dataclass
class RedLightResult(ToDict):
    evaluated: bool  # False: the network has no signalised link, or the log holds no light states
    crossings: list[dict] = field(default_factory=list)  # {frame, t, tls, link, lane, state} per stop line crossed
    violations: int = 0  # crossings on red

    @property
    def value(self) -> float:
        """1 without a red-light crossing, else 0 (like nuPlan's multipliers, but never multiplied in)."""
        return 0.0 if self.violations else 1.0


def ego_front(log: RunLog) -> np.ndarray:
    """[T, 2] the ego's front bumper centre (NaN where absent)."""
    e = log.ego_index
    half = 0.5 * float(log.length[e])
    h = log.heading[:, e]
    return np.stack([log.x[:, e] + half * np.cos(h), log.y[:, e] + half * np.sin(h)], -1)


def red_light_crossings(log: RunLog, lanemap) -> RedLightResult:
    signals = lanemap.signals
    state = log.extras.get("signal_state")
    if not len(signals) or state is None or np.shape(state) != (log.num_steps, len(signals)):
        return RedLightResult(evaluated=False)
    ok = ego_valid(log)
    front = ego_front(log)
    heading = log.heading[:, log.ego_index]
    lane = np.full(log.num_steps, -1, dtype=np.intp)
    if ok.any():
        lane[ok] = lanemap.match(front[ok], heading[ok])
    approaches = np.unique(signals.approach)
    crossings = []
    for k in np.flatnonzero(np.isin(lane[:-1], approaches) & ok[1:]) + 1:
        a = int(lane[k - 1])
        along = np.array([np.cos(lanemap.heading_end[a]), np.sin(lanemap.heading_end[a])])
        before, after = (front[k - 1:k + 1] - lanemap.centerline(a)[-1]) @ along
        if not before < 0.0 <= after:
            continue
        row = _connection_taken(lanemap, signals, a, front[k:k + FIT_FRAMES][ok[k:k + FIT_FRAMES]])
        code = int(state[k, row])
        crossings.append({"frame": int(k), "t": float(log.t[k]), "tls": signals.tls[row], "link": int(signals.link[row]),
                          "lane": lanemap.lane_ids[int(signals.lane[row])], "state": STATE_NAMES[code]})
    return RedLightResult(True, crossings, sum(c["state"] == STATE_NAMES[RED] for c in crossings))


def _connection_taken(lanemap, signals, approach: int, points: np.ndarray) -> int:
    """Row of the signalised connection from `approach` whose via lane the points follow best."""
    rows = np.flatnonzero(signals.approach == approach)
    if len(rows) == 1:
        return int(rows[0])
    fit = []
    for r in rows:
        _s, d = lanemap.frenet(points, np.full(len(points), signals.lane[r]))
        fit.append(np.nanmean(np.abs(d)) if np.isfinite(d).any() else np.inf)
    return int(rows[int(np.argmin(fit))])
