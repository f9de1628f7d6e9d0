"""Which junction lanes a traffic light controls, and SUMO's signal letters as four states.

nuPlan gives lane connectors a traffic-light status; SUMO's counterpart of a connector is the
junction-internal (via) lane of a connection, and a signalised connection names its light and its
index in the light's state string. So each signalised via lane carries its link's state: the
observation shows it on that lane, the red-light metric reads it where the ego crosses the stop line
(the end of the connection's approach lane).
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

GREEN, YELLOW, RED, UNKNOWN = 0, 1, 2, 3  # the order of the lane feature's one-hot (observation columns 8..11)
STATE_NAMES = ("green", "yellow", "red", "unknown")
# SUMO's letters (TraCI trafficlight states): G/g green (priority / yielding), y amber, u red-amber (still
# stop), r red, s stop-then-go (right turn on red), o/O off: no signal to read
_CODE = {"G": GREEN, "g": GREEN, "y": YELLOW, "Y": YELLOW, "u": RED, "r": RED, "R": RED, "s": RED}


def signal_codes(state: str) -> np.ndarray:
    """A light's state string -> one code per link index."""
    return np.array([_CODE.get(ch, UNKNOWN) for ch in state], dtype=np.int8)


@dataclass(frozen=True, eq=False)
class SignalLinks:
    """The signalised connections of a network whose via lane the LaneMap keeps, one row each."""

    lane: np.ndarray  # [K] LaneMap index of the connection's via lane
    approach: np.ndarray  # [K] LaneMap index of the lane the connection leaves (its end is the stop line)
    tls: tuple[str, ...]  # [K] traffic light id
    link: np.ndarray  # [K] index into that light's state string

    @classmethod
    def empty(cls) -> "SignalLinks":
        none = np.zeros(0, dtype=np.intp)
        return cls(none, none.copy(), (), none.copy())

    def __len__(self) -> int:
        return len(self.lane)

    @property
    def lights(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(self.tls))

    def codes(self, states: Mapping[str, str]) -> np.ndarray:
        """[K] state codes from each light's state string (a light missing or too short: UNKNOWN)."""
        out = np.full(len(self), UNKNOWN, dtype=np.int8)
        per_light = {tls: signal_codes(s) for tls, s in states.items()}
        for k, (tls, link) in enumerate(zip(self.tls, self.link)):
            codes = per_light.get(tls)
            if codes is not None and 0 <= link < len(codes):
                out[k] = codes[link]
        return out

    def lane_row(self, n_lanes: int) -> np.ndarray:
        """[n_lanes] the row of each LaneMap lane in this table, -1 for lanes no light controls."""
        row = np.full(n_lanes, -1, dtype=np.intp)
        row[self.lane] = np.arange(len(self))
        return row
