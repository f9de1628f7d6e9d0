"""Factor values as a grid file writes them: a scalar, a list, or a range table.

A range table is ``{min, max}`` plus exactly one of ``num`` (evenly spaced, both ends included),
``step`` (min, min + step, ... <= max) or ``samples`` (uniform random draws, reproducible through
``seed``). Everything is checked here, so a bad range fails while the grid is read, before any run.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from networks.errors import UserError

MAX_LEVELS = 10_000  # one factor with more levels than this is a typo, not an experiment
RANGE_KEYS = ("min", "max", "num", "step", "samples", "seed")
Scalar = (bool, int, float, str)


def fail(where: str, message: str) -> UserError:
    return UserError(f"grid {where}: {message}")


def _number(where: str, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise fail(where, f"range {key}={value!r} must be a finite number")
    return float(value)


def _count(where: str, key: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise fail(where, f"range {key}={value!r} must be an integer >= 1")
    if value > MAX_LEVELS:
        raise fail(where, f"range {key}={value} gives more than {MAX_LEVELS} levels")
    return value


def expand_range(where: str, table: dict, integer: bool = False) -> list:
    """The levels of one range table (ints where the factor is an integer)."""
    unknown = sorted(set(table) - set(RANGE_KEYS))
    if unknown:
        raise fail(where, f"unknown range key {unknown[0]!r}; a range takes {', '.join(RANGE_KEYS)}")
    if "min" not in table or "max" not in table:
        raise fail(where, "a range needs both min and max")
    lo, hi = _number(where, "min", table["min"]), _number(where, "max", table["max"])
    if lo > hi:
        raise fail(where, f"bad range: min {table['min']} > max {table['max']}")
    modes = [k for k in ("num", "step", "samples") if k in table]
    if len(modes) != 1:
        raise fail(where, "a range needs exactly one of num, step or samples")
    if "seed" in table and modes[0] != "samples":
        raise fail(where, "seed only applies to samples")
    mode = modes[0]
    if mode == "num":
        values = np.linspace(lo, hi, _count(where, "num", table["num"]))
    elif mode == "step":
        step = _number(where, "step", table["step"])
        if step <= 0:
            raise fail(where, f"bad range: step {table['step']} must be > 0")
        n = math.floor((hi - lo) / step + 1e-9) + 1
        if n > MAX_LEVELS:
            raise fail(where, f"range min..max by step gives {n} levels (at most {MAX_LEVELS})")
        values = lo + step * np.arange(n)
    else:
        seed = table.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise fail(where, f"range seed={seed!r} must be an integer")
        n = _count(where, "samples", table["samples"])
        rng = np.random.default_rng(seed)
        if integer:
            values = rng.integers(math.ceil(lo), math.floor(hi), endpoint=True, size=n)
        else:
            values = rng.uniform(lo, hi, size=n)
    if integer:
        if any(abs(v - round(v)) > 1e-9 for v in values):
            raise fail(where, f"range gives non-integer levels for an integer factor: {list(values)[:4]}")
        return _dedupe([int(round(v)) for v in values])
    return _dedupe([round(float(v), 9) for v in values])


def expand(where: str, value: Any, integer: bool = False) -> list:
    """Levels of a factor: [scalar], the list itself, or a range table's levels; never empty."""
    if isinstance(value, dict):
        return expand_range(where, value, integer)
    if isinstance(value, list):
        if not value:
            raise fail(where, "is empty; give at least one value")
        out: list = []
        for i, item in enumerate(value):
            if isinstance(item, dict):
                out.extend(expand_range(f"{where}[{i}]", item, integer))
            elif isinstance(item, Scalar):
                out.append(item)
            else:
                raise fail(where, f"item {i} ({item!r}) must be a value or a range table")
        return _dedupe(out)
    if isinstance(value, Scalar):
        return [value]
    raise fail(where, f"{value!r} is not a value, a list or a range table")


def _dedupe(values: list) -> list:
    seen: list = []
    for v in values:
        if not any(type(v) is type(s) and v == s for s in seen):
            seen.append(v)
    return seen
