"""Stress on a real-road network: every highway kind of the library, the IDM ego, N seeds: does every
scene find its adversary on a network that is not its own?

Run: nice -n 10 python benchmarks/bench_real_roads.py [--network N] [--seeds 5] [--workers 1] [-o DIR]

N is any network `sumo-bridge stress --network` takes (.net.xml, .osm, .xodr, .sumocfg, ...); without it the
benchmark writes an OpenStreetMap motorway (3 km, 3 lanes, an on-ramp at 1.5 km, a cycle path beside it;
tests/osm_helpers.py) and uses that. It runs `sumo-bridge stress` for the scenes cut-in-*, lead-brake-* and
combined-* with the IDM ego into DIR (resumable) and prints per scene and per kind: the seeds with an
adversary candidate / the seeds, the No-Adv and Adv score means, and whether the kind meets the criterion
(a candidate in >= 3 of 5 seeds, No-Adv >= 90) in every one of its scenes.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SCENES = "cut-in-*,lead-brake-*,combined-*"
MIN_SHARE, MIN_SCORE = 3 / 5, 90.0


def _mean(values: list[float]) -> float:
    return sum(values) / len(values) if values else float("nan")


def summarise(records: list[dict], seeds: int) -> tuple[str, bool]:
    """One line per scene and per kind; whether every kind meets the criterion."""
    by_scene: dict[str, list[dict]] = {}
    for r in records:
        by_scene.setdefault(r["scenario"], []).append(r)
    lines = [f"{'scene':<26} {'kind':<11} {'candidate':>9} {'No-Adv':>7} {'Adv':>7}  skipped because"]
    kinds: dict[str, bool] = {}
    for name in sorted(by_scene):
        rs = by_scene[name]
        ran = [r for r in rs if "no_adv" in r]
        no_adv, adv = _mean([r["no_adv"]["score"] for r in ran]), _mean([r["adv"]["score"] for r in ran])
        ok = len(ran) >= MIN_SHARE * seeds and no_adv >= MIN_SCORE
        kind = rs[0]["kind"]
        kinds[kind] = kinds.get(kind, True) and ok
        why = sorted({r.get("skipped") or r.get("error", "") for r in rs if "no_adv" not in r})
        lines.append(f"{name:<26} {kind:<11} {len(ran):>4} / {seeds:<2} {no_adv:>7.2f} {adv:>7.2f}  "
                     + ("; ".join(w[:90] for w in why) if why else "-"))
    lines.append("kinds meeting >= 3/5 seeds with a candidate and No-Adv >= 90 in every scene: "
                 + ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in sorted(kinds.items())))
    return "\n".join(lines), all(kinds.values())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--network", default=None, help="network file (default: a test-written OSM motorway)")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--duration", type=float, default=None, help="override the scenes' duration (s)")
    ap.add_argument("-o", "--out", default="runs/bench-real-roads")
    args = ap.parse_args(argv)

    from scenarios.stress.table import load_records
    from sumo_bridge_cli.main import main as cli

    with tempfile.TemporaryDirectory(prefix="bench-real-roads-") as tmp:
        network = args.network
        if network is None:
            from tests.osm_helpers import write_osm

            network = str(write_osm(Path(tmp) / "motorway-3lane.osm", length=3000.0, lanes=3, ramp_at=1500.0))
        t0 = time.perf_counter()
        cmd = ["stress", "--network", network, "--planner", "idm", "--scenarios", SCENES, "--seeds", str(args.seeds),
               "--workers", str(args.workers), "-o", args.out, "--quiet"]
        if args.duration is not None:
            cmd += ["--duration", str(args.duration)]
        code = cli(cmd)
        wall = time.perf_counter() - t0
    label = Path(network).name  # the store may hold other networks' and seeds' jobs (a resumed -o)
    records = [r for r in load_records(args.out) if r["planner"] == "idm" and r["seed"] < args.seeds
               and r["factors"]["network"] == label]
    text, ok = summarise(records, args.seeds)
    print(f"\nnetwork {Path(network).name}, {args.seeds} seeds, IDM ego, {wall:.0f} s wall (stress exit {code})")
    print(text)
    return 0 if ok and code == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
