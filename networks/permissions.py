"""Lane permissions: which vehicle classes a SUMO lane admits (its net.xml ``allow`` / ``disallow``).

SUMO's rule: neither attribute -> every class; ``allow`` wins where both are given (SUMO warns and ignores
``disallow``); ``all`` stands for every class. sumolib's own reader takes ``allow="all"`` literally (a lane
that then admits nobody), so the class sets are normalised here.
"""
from __future__ import annotations

from collections.abc import Iterable

EGO_VCLASS = "passenger"  # the ego's SUMO vClass (SUMO's default vType class too)


def _all_classes() -> frozenset[str]:
    from sumolib.net.lane import SUMO_VEHICLE_CLASSES  # noqa: PLC0415 - heavy import

    return frozenset(SUMO_VEHICLE_CLASSES)


def parse_classes(allow: str | None, disallow: str | None) -> frozenset[str]:
    """The classes a lane with these attribute strings admits."""
    every = _all_classes()
    if allow is not None and allow.strip():
        names = set(allow.split())
        return every if "all" in names else frozenset(names)
    if disallow is not None and disallow.strip():
        names = set(disallow.split())
        return frozenset() if "all" in names else every - names
    return every


def normalise(classes: Iterable[str]) -> frozenset[str]:
    """A class set as sumolib read it, with ``all`` expanded."""
    names = frozenset(classes)
    return _all_classes() if "all" in names else names


def check_vclass(vclass: str) -> str:
    """The name if SUMO knows it, else a UserError listing the classes."""
    from networks.errors import UserError  # noqa: PLC0415

    every = _all_classes()
    if vclass not in every:
        raise UserError(f"unknown vehicle class '{vclass}'; choose one of: {', '.join(sorted(every))}")
    return vclass


def describe(classes: frozenset[str]) -> str:
    """Short text for a class set: 'all', 'none' or the names."""
    if not classes:
        return "none"
    if classes == _all_classes():
        return "all"
    return " ".join(sorted(classes))
