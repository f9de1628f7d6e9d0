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
from functools import cached_property

import numpy as np

GREEN, YELLOW, RED, UNKNOWN = 0, 1, 2, 3  # the order of the lane feature's one-hot (observation columns 8..11)
STATE_NAMES = ("green", "yellow", "red", "unknown")
# SUMO's letters (TraCI trafficlight states): G/g green (priority / yielding), y amber, u red-amber (still
# stop), r red, s stop-then-go (right turn on red), o/O off: no signal to read
_CODE = {"G": GREEN, "g": GREEN, "y": YELLOW, "Y": YELLOW, "u": RED, "r": RED, "R": RED, "s": RED}


_LUT = np.full(256, UNKNOWN, dtype=np.int8)
for _ch, _code in _CODE.items():
    _LUT[ord(_ch)] = _code


def signal_codes(state: str) -> np.ndarray:
    """A light's state string -> one code per link index."""
    return _LUT[np.frombuffer(state.encode("ascii", "replace"), dtype=np.uint8)]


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
        if not len(self):
            return out
        lights, light_of = self._light_rows
        offset, size = np.zeros(len(lights), np.intp), np.zeros(len(lights), np.intp)
        parts, total = [], 0
        for i, tls in enumerate(lights):  # one string per light, every link of every light in one array
            state = states.get(tls)
            if state is not None:
                parts.append(signal_codes(state))
                offset[i], size[i] = total, len(state)
                total += len(state)
        if not parts:
            return out
        link = np.asarray(self.link, dtype=np.intp)
        ok = (link >= 0) & (link < size[light_of])
        out[ok] = np.concatenate(parts)[offset[light_of[ok]] + link[ok]]
        return out

    @cached_property
    def _light_rows(self) -> tuple[tuple[str, ...], np.ndarray]:
        """The lights, and each row's index among them."""
        lights = self.lights
        index = {tls: i for i, tls in enumerate(lights)}
        return lights, np.array([index[tls] for tls in self.tls], dtype=np.intp)

    def lane_row(self, n_lanes: int) -> np.ndarray:
        """[n_lanes] the row of each LaneMap lane in this table, -1 for lanes no light controls."""
        row = np.full(n_lanes, -1, dtype=np.intp)
        row[self.lane] = np.arange(len(self))
        return row
