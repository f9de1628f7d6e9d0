"""Benchmark: convert a generated city-scale nuPlan map (>= 5,000 lanes + connectors).

    python benchmarks/bench_nuplan_convert.py [--nx 15 --ny 15] [--check]

Prints the map size, the conversion wall time (read, validate, netconvert, id map, drivable area)
and the process's peak resident memory (resource.getrusage, children = netconvert counted apart).
"""
from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path


def peak_mib(who: int) -> float:
    rss = resource.getrusage(who).ru_maxrss
    return rss / (1024 * 1024) if sys.platform == "darwin" else rss / 1024


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nx", type=int, default=15)
    ap.add_argument("--ny", type=int, default=15)
    ap.add_argument("--check", action="store_true", help="also time the fidelity report")
    args = ap.parse_args(argv)

    from networks.nuplan.convert import convert
    from networks.nuplan.testmaps import grid_city

    with tempfile.TemporaryDirectory() as tmp:
        gpkg = Path(tmp) / "city.gpkg"
        t0 = time.perf_counter()
        grid_city(gpkg, args.nx, args.ny)
        t_write = time.perf_counter() - t0
        t0 = time.perf_counter()
        conv = convert(gpkg, Path(tmp) / "city.net.xml", progress=False)
        t_convert = time.perf_counter() - t0
        out = {
            "grid": f"{args.nx}x{args.ny}",
            "lanes": conv.map.n_lanes,
            "connectors": conv.map.n_connectors,
            "gpkg_mib": gpkg.stat().st_size / 2**20,
            "net_mib": conv.net.stat().st_size / 2**20,
            "write_map_s": t_write,
            "convert_s": t_convert,
        }
        if args.check:
            t0 = time.perf_counter()
            from networks.nuplan.fidelity import fidelity_report

            report = fidelity_report(conv.map, conv.net, conv.ids)
            out["check_s"] = time.perf_counter() - t0
            out["check_passed"] = report["passed"]
        out["peak_rss_mib_python"] = peak_mib(resource.RUSAGE_SELF)
        out["peak_rss_mib_netconvert"] = peak_mib(resource.RUSAGE_CHILDREN)
    print(f"nuPlan map {out['grid']} grid: {out['lanes']} lanes + {out['connectors']} connectors = "
          f"{out['lanes'] + out['connectors']} ({out['gpkg_mib']:.1f} MiB gpkg -> {out['net_mib']:.1f} MiB net)")
    print(f"  convert   {out['convert_s']:.1f} s wall (writing the test map took {out['write_map_s']:.1f} s)")
    if "check_s" in out:
        print(f"  --check   {out['check_s']:.1f} s, passed={out['check_passed']}")
    print(f"  peak RSS  {out['peak_rss_mib_python']:.0f} MiB python, {out['peak_rss_mib_netconvert']:.0f} MiB netconvert")
    return out


if __name__ == "__main__":
    main()
