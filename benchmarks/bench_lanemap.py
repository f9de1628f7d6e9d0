"""Time LaneMap's vectorised lane matching + Frenet projection against sumolib's per-call helpers.

Run: python benchmarks/bench_lanemap.py [--points 50] [--seed 0] [--network highway-curved]
Uses the network cache (SUMO_BRIDGE_CACHE or the user cache dir) to build the network once.
Reports the best of several repeats (least disturbed by other load) and the median.
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

import numpy as np


def _time(fn, number: int, repeat: int = 7) -> tuple[float, float]:
    """(best, median) seconds per call."""
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        runs.append((time.perf_counter() - t0) / number)
    return min(runs), statistics.median(runs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--network", default="highway-curved", help="preset or .net.xml (default highway-curved)")
    ap.add_argument("--radius", type=float, default=4.0, help="search radius for sumolib.getNeighboringLanes (m)")
    args = ap.parse_args()

    import sumolib
    from sumolib.geomhelper import polygonOffsetWithMinimumDistanceToPoint

    from networks import LaneMap, resolve_network

    path = resolve_network(args.network)
    lm = LaneMap.from_net(path)
    warnings.filterwarnings("ignore", message=".*rtree.*")  # sumolib without rtree is the setup measured
    net = sumolib.net.readNet(str(path))

    rng = np.random.default_rng(args.seed)
    pool = np.flatnonzero(~lm.is_internal)
    lanes = rng.choice(pool, args.points)
    s = rng.uniform(0.0, lm.length[lanes])
    d = rng.uniform(-0.45, 0.45, args.points) * lm.width[lanes]
    xy, heading = lm.to_xy(lanes, s, d)
    n = args.points

    def ours() -> None:
        lm.frenet(xy, lm.match(xy, heading))

    def ours_locate() -> None:
        lm.locate(xy, heading)

    def theirs() -> None:
        for x, y in xy:
            found = net.getNeighboringLanes(x, y, args.radius)
            lane = min(found, key=lambda pair: pair[1])[0]
            polygonOffsetWithMinimumDistanceToPoint((x, y), lane.getShape())

    nearest = [min(net.getNeighboringLanes(x, y, args.radius), key=lambda pair: pair[1])[0] for x, y in xy]

    def their_neighbours() -> None:
        for x, y in xy:
            net.getNeighboringLanes(x, y, args.radius)

    def their_offsets() -> None:
        for (x, y), lane in zip(xy, nearest):
            polygonOffsetWithMinimumDistanceToPoint((x, y), lane.getShape())

    ours()
    lm.locate(xy, heading)  # warm caches
    best_o, med_o = _time(ours, number=200)
    best_l, med_l = _time(ours_locate, number=200)
    best_t, med_t = _time(theirs, number=3)
    best_n, _ = _time(their_neighbours, number=3)
    best_p, _ = _time(their_offsets, number=3)
    us = 1e6 / n
    points_per_lane = np.mean([len(lm.centerline(i)) for i in pool])
    print(f"network: {args.network} ({lm.n_lanes} lanes), {n} points, sumolib radius {args.radius} m")
    print(f"LaneMap.match + frenet : {best_o * us:8.2f} us/point (median {med_o * us:.2f})")
    print(f"LaneMap.locate         : {best_l * us:8.2f} us/point (median {med_l * us:.2f})")
    print(f"sumolib per-call       : {best_t * us:8.2f} us/point (median {med_t * us:.2f})")
    print(f"  getNeighboringLanes  : {best_n * us:8.2f} us/point")
    print(f"  polygonOffset...     : {best_p * us:8.2f} us/point ({points_per_lane:.0f} shape points per lane)")
    print(f"speed-up match+frenet  : {best_t / best_o:8.1f}x   locate: {best_t / best_l:.1f}x")


if __name__ == "__main__":
    main()
