"""`sumo-bridge convert-nuplan`: a nuPlan map.gpkg -> SUMO .net.xml (+ id map, drivable area, report)."""
from __future__ import annotations

import json
import sys

from .args import writable_file


def add_parser(sub) -> None:
    p = sub.add_parser(
        "convert-nuplan",
        help="convert a nuPlan map (GeoPackage) into a SUMO network",
        description="Convert a nuPlan map.gpkg (whole, or cropped) into a SUMO .net.xml in the map's UTM "
                    "coordinates. Beside it: OUT.idmap.json (nuPlan lane/connector <-> SUMO lane/connection) and "
                    "OUT.drivable.poly.xml (the map's drivable area, read by LaneMap); with --check also "
                    "OUT.report.json. Exit 2 on bad input, 1 when --check finds a fidelity failure.",
    )
    p.add_argument("map", metavar="MAP.gpkg", help="nuPlan map file (maps/<city>/<version>/map.gpkg)")
    p.add_argument("-o", "--out", required=True, metavar="OUT.net.xml", help="output network file")
    crop = p.add_mutually_exclusive_group()
    crop.add_argument("--around", metavar="X,Y,R", help="keep lane groups within R m of (X, Y), map metres")
    crop.add_argument("--bbox", metavar="X0,Y0,X1,Y1", help="keep lane groups inside this box, map metres")
    p.add_argument("--check", action="store_true", help="run the fidelity checks and print the report")
    p.add_argument("--json", action="store_true", help="with --check: print the report as JSON")
    p.add_argument("--lenient", action="store_true",
                   help="skip bad features (and what depends on them) instead of failing; they are listed")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=execute)


def execute(args) -> int:
    from networks.nuplan.convert import convert, summary
    from networks.nuplan.crop import around, bbox, parse_floats
    from networks.nuplan.fidelity import format_report

    writable_file(args.out)
    region = None
    if args.around:
        region = around(*parse_floats(args.around, 3, "--around"))
    elif args.bbox:
        region = bbox(*parse_floats(args.bbox, 4, "--bbox"))
    conv = convert(args.map, args.out, region=region, lenient=args.lenient, check=args.check,
                   progress=not args.quiet)
    print(summary(conv))
    if conv.skipped and not args.check:
        print(f"skipped ({len(conv.skipped)}):")
        for line in conv.skipped:
            print(f"  {line}")
    if conv.report is not None:
        print(json.dumps(conv.report, indent=1) if args.json else format_report(conv.report))
        if not conv.report["passed"]:
            print("sumo-bridge: fidelity check failed", file=sys.stderr)
            return 1
    return 0
