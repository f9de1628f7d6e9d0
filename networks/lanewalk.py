"""The one walk along a network's lane graph: from a start lane, lane after lane, until a length is covered.

Route paths, a vehicle's intended lane sequence, the stress miner's lane path around the ego and the
guidance's ego-lane polyline all follow lanes ahead (or behind) of one lane; they differ only in which
lanes they may take, how they choose among several, whether they may come back to a lane and whether a
lane that ends may hand over to its neighbour. Those are the parameters here.
"""
from __future__ import annotations

from collections.abc import Container
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .lanemap import LaneMap


def walk(lm: LaneMap, start: int, length: float, *, forward: bool = True, allowed: Container[int] | None = None,
         straightest: bool = True, count_start: bool = False, revisit: bool = True, change_lanes: bool = False,
         max_lanes: int = 100_000) -> list[int]:
    """Lanes from `start` (listed first) along successors (forward) or predecessors, until their summed length
    reaches `length`, no lane goes on, or `max_lanes` are listed.

    allowed: the lanes the walk may take (None: any). straightest: choose the next lane of least
    `LaneMap.continuation_cost` (the first on a tie; always measured in driving direction), else the first one
    listed. count_start: the start lane's length counts towards `length`. revisit: a lane may be taken again
    (loops); else each lane once. change_lanes: where no allowed lane goes on (a lane drop, an acceleration
    lane), move to the neighbour away from the kerb (the overtaking side: left, right on a lefthand net), else
    the other one, that is allowed, not yet taken and goes on, the way a driver must.
    """
    links = lm.successors if forward else lm.predecessors

    def ok(j: int) -> bool:
        return allowed is None or j in allowed

    def cost(j: int) -> float:
        return lm.continuation_cost(cur, j) if forward else lm.continuation_cost(j, cur)

    cur = int(start)
    path, seen = [cur], {cur}
    total = float(lm.length[cur]) if count_start else 0.0
    while total < length and len(path) < max_lanes:
        options = [j for j in map(int, links[cur]) if ok(j) and (revisit or j not in seen)]
        if options:
            cur = min(options, key=cost) if straightest else options[0]
        else:
            inner = (lm.right[cur], lm.left[cur]) if lm.lefthand else (lm.left[cur], lm.right[cur])
            side = [j for j in map(int, inner) if change_lanes and j >= 0 and ok(j)
                    and j not in seen and any(ok(int(k)) for k in links[j])]
            if not side:
                break
            cur = side[0]
        path.append(cur)
        seen.add(cur)
        total += float(lm.length[cur])
    return path
