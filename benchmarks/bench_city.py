"""City scale: the bridge's per-step cost against the number of vehicles in the network, SUMO's own step beside it.

Run: nice -n 10 python benchmarks/bench_city.py [--grid 14] [--levels 100,1000,3000] [--duration 10] [-o DIR]

It writes a city the way a SUMO user brings one: a signalised grid (netgenerate, GRID x GRID junctions, 200 m
blocks, two lanes each way), a trip file whose demand begins at 25200 s (routed by SUMO) and a .sumocfg naming
both. For each level it scales the demand so that about that many vehicles are in the network when the ego
enters, takes the ego from the demand (`ego = "auto"`) after a fixed warm-up, and drives it with IDM for
--duration s. It prints, per level: vehicles in the network at the ego's entry, SUMO's step, the bridge's
per-step cost (reading states + observation + push, not SUMO's step, not the planner), one observation, and
the bridge's cost as a ratio of its cost at the first level and of SUMO's step, all measured in this run.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

BEGIN, WARMUP, TRAVEL_S = 25200, 200.0, 245.0  # s; TRAVEL_S: a rough mean trip time, to scale the demand


def write_city(d: Path, grid: int, vehicles: int, seed: int = 0) -> Path:
    import numpy as np
    import sumolib

    from networks.sumo_tools import find_tool

    net = d / "city.net.xml"
    if not net.is_file():
        subprocess.run([find_tool("netgenerate"), "--grid", "--grid.number", str(grid), "--grid.length", "200",
                        "--default-junction-type", "traffic_light", "-L", "2", "-o", str(net)],
                       check=True, capture_output=True)
    edges = [e.getID() for e in sumolib.net.readNet(str(net)).getEdges() if e.allows("passenger")]
    rate = vehicles / TRAVEL_S  # vehicles per second: about `vehicles` on the road after a trip time
    n = int(rate * (WARMUP + 400.0))
    rng = np.random.default_rng(seed)
    lines = []
    for k in range(n):
        a, b = rng.choice(edges, 2, replace=False)
        lines.append(f'  <trip id="t{k}" type="car" depart="{BEGIN + k / rate:.2f}" from="{a}" to="{b}" '
                     'departLane="best" departSpeed="max"/>')
    routes = d / f"demand{vehicles}.rou.xml"
    routes.write_text('<routes>\n  <vTypeDistribution id="car"><vType id="a" length="4.5" probability="0.8"/>'
                      '<vType id="b" length="7.0" probability="0.2"/></vTypeDistribution>\n'
                      + "\n".join(lines) + "\n</routes>\n")
    cfg = d / f"city{vehicles}.sumocfg"
    cfg.write_text(f'<configuration><input><net-file value="{net.name}"/><route-files value="{routes.name}"/>'
                   f'</input><time><begin value="{BEGIN}"/></time></configuration>\n')
    return cfg


def measure(cfg: Path, duration: float) -> dict:
    import numpy as np

    from networks.sumocfg import check_routes
    from scenarios.closed_loop import RunSetup, drive
    from scenarios.scene import SceneWorld
    from scenarios.scene_config import AUTO_EGO, SceneConfig

    scn = SceneConfig(network=str(cfg), routes=check_routes(str(cfg)), begin=float(BEGIN), warmup=WARMUP,
                      ego=AUTO_EGO, duration=duration)
    with tempfile.TemporaryDirectory() as tmp:
        loop = drive(RunSetup(SceneWorld.of(scn), "idm", progress=False), work_dir=Path(tmp)).loop
    t = loop.timings.per_step_ms()
    present = np.isfinite(loop.log.x).sum(axis=1)
    return {"vehicles": int(present[0]), "vehicles_end": int(present[-1]), "sumo_step": t["sumo_step"],
            "bridge": t["read"] + t["observation"] + t["bridge"], "read": t["read"], "loop": t["bridge"],
            "observation": t["observation_per_call"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grid", type=int, default=14, help="junctions per side (default 14)")
    ap.add_argument("--levels", default="100,1000,3000", help="vehicles in the network, comma-separated")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated s of the closed loop per level")
    ap.add_argument("-o", "--out", default=None, help="where the city is written (default: a temporary directory)")
    args = ap.parse_args(argv)
    d = Path(args.out or tempfile.mkdtemp(prefix="bench-city-"))
    d.mkdir(parents=True, exist_ok=True)
    rows = []
    from networks.lanemap import LaneMap
    from sumo_bridge.observation import ObservationBuilder, ObservationConfig

    write_city(d, args.grid, 10)  # the network, its lane segments cut once (as every later run of the process)
    ObservationBuilder(LaneMap.from_net(d / "city.net.xml")).segments_for(ObservationConfig())
    for level in [int(v) for v in args.levels.split(",")]:
        rows.append((level, measure(write_city(d, args.grid, level), args.duration)))
    base = rows[0][1]["bridge"]
    print(f"city {args.grid}x{args.grid} signalised grid, IDM ego from the demand, {args.duration:g} s per level "
          "(ms per 0.1 s step)")
    print(f"{'target':>6} {'vehicles':>9} {'sumo step':>9} {'bridge':>7} {'read':>6} {'loop':>6} "
          f"{'obs/call':>8} {'bridge/first':>12} {'bridge/sumo':>11}")
    for level, r in rows:
        print(f"{level:>6} {r['vehicles']:>9} {r['sumo_step']:>9.2f} {r['bridge']:>7.2f} {r['read']:>6.2f} "
              f"{r['loop']:>6.2f} {r['observation']:>8.2f} {r['bridge'] / base:>12.2f} "
              f"{r['bridge'] / max(r['sumo_step'], 1e-9):>11.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
