"""What a number may be: one definition used by the command line and by every file the project reads.

A hostile or mistyped value (nan, inf, 1e9, -1) must fail where it is read, naming the flag or key,
before any simulation starts; huge values would otherwise allocate without bound or hang SUMO.
It lives in the lowest layer so networks, scenarios and the CLI share the same bounds.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from .errors import UserError


@dataclass(frozen=True)
class Bound:
    """A finite number (an integer where asked) within [low, high]; `above` makes the low end open."""

    low: float | None = None
    high: float | None = None
    above: bool = False
    integer: bool = False

    def describe(self) -> str:
        parts = ["an integer" if self.integer else "a finite number"]
        if self.low is not None:
            parts.append(f"{'>' if self.above else '>='} {self.low:g}")
        if self.high is not None:
            parts.append(f"<= {self.high:g}")
        return " ".join(parts[:1]) + (" " + " and ".join(parts[1:]) if parts[1:] else "")

    def problem(self, value: Any) -> str | None:
        """Why `value` does not fit, or None when it does."""
        if isinstance(value, bool):
            return f"must be {self.describe()}"
        if self.integer and isinstance(value, float) and value.is_integer():
            value = int(value)
        if not isinstance(value, int if self.integer else (int, float)) or not math.isfinite(value):
            return f"must be {self.describe()}"
        if self.low is not None and (value <= self.low if self.above else value < self.low):
            return f"must be {self.describe()}"
        if self.high is not None and value > self.high:
            return f"must be {self.describe()}"
        return None

    def check(self, where: str, value: Any) -> Any:
        """`value` if it fits, else a UserError: '<where> = <value> must be ...'."""
        why = self.problem(value)
        if why is not None:
            raise UserError(f"{where} = {value!r} {why}")
        return int(value) if self.integer else value

    def parse(self, text: str) -> int | float:
        """A command-line string as a number within the bound; ValueError says why (argparse names the flag)."""
        try:
            value: Any = int(text) if self.integer else float(text)
        except ValueError:
            raise ValueError(f"{text!r} is not {'an integer' if self.integer else 'a number'}") from None
        why = self.problem(value)
        if why is not None:
            raise ValueError(f"{text} {why}")
        return value


POSITIVE = Bound(0.0, above=True)
NON_NEGATIVE = Bound(0.0)
SEED = Bound(0, 2**31 - 1, integer=True)  # SUMO's --seed is a C int
WORKERS = Bound(1, 1024, integer=True)
TIMEOUT_S = Bound(0.0, 7 * 24 * 3600.0, above=True)
DURATION_S = Bound(0.0, 3600.0, above=True)  # simulated seconds of one run: a scene's, an OpenSCENARIO file's
