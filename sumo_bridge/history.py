"""Agent history at 10 Hz: every vehicle's state every step, in growing [T, A] arrays.

Each agent gets a stable column the first time it is seen, so a window of past frames for a set of
agents is one fancy-indexing read. The same structure is rebuilt from a saved run log, which is
how the observation builder works on recorded data exactly as it does live. Beside the agents it
keeps each step's traffic-light state codes of the network's signalised links ([T, K], networks.signals).
"""
from __future__ import annotations

import numpy as np

from networks.signals import UNKNOWN

from .states import VehicleStates

FIELDS = ("x", "y", "heading", "speed", "accel")


class AgentHistory:
    def __init__(self, dt: float = 0.1, capacity_steps: int = 512, capacity_agents: int = 128, num_signals: int = 0):
        self.dt = dt
        self.t = np.full(capacity_steps, np.nan)
        self.signals = np.full((capacity_steps, num_signals), UNKNOWN, dtype=np.int8)
        self.data = {k: np.full((capacity_steps, capacity_agents), np.nan) for k in FIELDS}
        self.length = np.full(capacity_agents, np.nan)
        self.width = np.full(capacity_agents, np.nan)
        self.ids: list[str] = []
        self.column: dict[str, int] = {}
        self.num_steps = 0

    def _grow(self, steps: int, agents: int) -> None:
        T, A = self.data["x"].shape
        nT, nA = max(T, steps), max(A, agents)
        if (nT, nA) == (T, A):
            return
        nT, nA = (max(2 * T, nT) if nT > T else T), (max(2 * A, nA) if nA > A else A)
        self.t = np.concatenate([self.t, np.full(nT - T, np.nan)])
        self.signals = np.concatenate([self.signals, np.full((nT - T, self.signals.shape[1]), UNKNOWN, np.int8)])
        for k, arr in self.data.items():
            grown = np.full((nT, nA), np.nan)
            grown[:T, :A] = arr
            self.data[k] = grown
        self.length = np.concatenate([self.length, np.full(nA - A, np.nan)])
        self.width = np.concatenate([self.width, np.full(nA - A, np.nan)])

    def columns_of(self, ids: list[str]) -> np.ndarray:
        cols = np.empty(len(ids), dtype=int)
        for k, vid in enumerate(ids):
            c = self.column.get(vid)
            if c is None:
                c = self.column[vid] = len(self.ids)
                self.ids.append(vid)
            cols[k] = c
        return cols

    def append(self, t: float, states: VehicleStates, signals: np.ndarray | None = None) -> None:
        """One step; `signals`: [K] state codes (None: every light unknown)."""
        cols = self.columns_of(states.ids)
        self._grow(self.num_steps + 1, len(self.ids))
        i = self.num_steps
        self.t[i] = t
        if signals is not None:
            self.signals[i] = signals
        for k in FIELDS:
            self.data[k][i, cols] = getattr(states, k)
        self.length[cols] = states.length
        self.width[cols] = states.width
        self.num_steps += 1

    def present(self, step: int = -1) -> np.ndarray:
        """Columns of the agents present at a step (default: the latest)."""
        i = step % self.num_steps
        return np.flatnonzero(np.isfinite(self.data["x"][i, : len(self.ids)]))

    def window(self, step: int, frames: int, cols: np.ndarray) -> dict[str, np.ndarray]:
        """[frames, len(cols)] arrays of the `frames` steps up to and including `step`, NaN before the start."""
        i = step % self.num_steps
        rows = np.arange(i - frames + 1, i + 1)
        valid = rows >= 0
        out = {}
        for k in FIELDS:
            w = np.full((frames, len(cols)), np.nan)
            w[valid] = self.data[k][np.ix_(rows[valid], cols)]  # only these columns, however many agents
            out[k] = w
        return out

    def trimmed(self) -> dict[str, np.ndarray]:
        """The recorded arrays without spare capacity."""
        T, A = self.num_steps, len(self.ids)
        return {"t": self.t[:T].copy(), **{k: v[:T, :A].copy() for k, v in self.data.items()},
                "length": self.length[:A].copy(), "width": self.width[:A].copy(), "signals": self.signals[:T].copy()}

    @classmethod
    def from_arrays(cls, dt: float, ids, t, length, width, signals: np.ndarray | None = None,
                    **series: np.ndarray) -> "AgentHistory":
        """Rebuild from recorded arrays ([T, A] per field, signals [T, K]), e.g. a RunLog's."""
        T, A = np.shape(series["x"])
        K = 0 if signals is None else np.shape(signals)[1]
        h = cls(dt, capacity_steps=max(T, 1), capacity_agents=max(A, 1), num_signals=K)
        if signals is not None:
            h.signals[:T] = signals
        h.ids = [str(i) for i in ids]
        h.column = {vid: c for c, vid in enumerate(h.ids)}
        h.t[:T] = t
        for k in FIELDS:
            h.data[k][:T, :A] = series[k]
        h.length[:A], h.width[:A] = length, width
        h.num_steps = T
        return h

    @classmethod
    def from_runlog(cls, log) -> "AgentHistory":
        """The history a saved run had (sumo_bridge.runlog.RunLog), light states included."""
        return cls.from_arrays(log.dt, log.agent_ids, log.t, log.length, log.width, log.extras.get("signal_state"),
                               **{k: getattr(log, k) for k in FIELDS})
