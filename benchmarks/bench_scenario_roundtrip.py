"""Scenario export round trip: export stored Adv runs to OpenSCENARIO + OpenDRIVE and replay each.

For each Adv run of the chosen scenes (default combined-*) in a batch store: `stress --export all`'s
export with `--background all`, every .xosc checked against the OpenSCENARIO 1.2 XSD and every .xodr
against the OpenDRIVE 1.7 core XSD, then `run --scenario` with the run's own planner. Printed: how often
the replay reproduces the outcome (an at-fault ego collision or not) and the adversary's position
error (max and mean over runs of the per-run max). The store is copied first (result.json, runlog.npz of
each Adv run): nothing is written beside the source.

    nice -n 10 python benchmarks/bench_scenario_roundtrip.py --store /work/bench/lib/fast [--limit N]
"""
from __future__ import annotations

import argparse
import fnmatch
import json
import shutil
import sqlite3
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from scenarios.openscenario.batch import export_store  # noqa: E402
from scenarios.closed_loop import RunSetup, run as run_setup  # noqa: E402
from scenarios.openscenario.replay import ScriptWorld  # noqa: E402
from scenarios.openscenario.schema import ODR_XSD, OSC_XSD, schema_errors  # noqa: E402
from sumo_bridge.runlog import ROLE_ADVERSARY, RunLog  # noqa: E402


def copy_store(src: Path, dst: Path, scenes: str, planners: set[str], limit: int | None) -> int:
    """The store file and the Adv runs of matching rows (only what the export reads)."""
    dst.mkdir(parents=True, exist_ok=True)
    conn = sqlite3.connect(f"file:{src / 'results.sqlite'}?immutable=1", uri=True)
    rows = conn.execute("SELECT config_hash, scenario, planner, run_dir FROM runs WHERE status = 'done' "
                        "ORDER BY scenario, seed, planner").fetchall()
    conn.close()
    keep = [r for r in rows if fnmatch.fnmatch(r[1], scenes) and r[2] in planners and r[3]]
    keep = keep[:limit] if limit else keep
    out = sqlite3.connect(dst / "results.sqlite")
    src_conn = sqlite3.connect(f"file:{src / 'results.sqlite'}?immutable=1", uri=True)
    src_conn.backup(out)
    src_conn.close()
    marks = ",".join("?" * len(keep))
    out.execute(f"DELETE FROM runs WHERE config_hash NOT IN ({marks})", [r[0] for r in keep])
    out.commit()
    out.close()
    for _, _, _, run_dir in keep:
        adv = src / run_dir / "adv"
        if (adv / "result.json").is_file():
            (dst / run_dir / "adv").mkdir(parents=True, exist_ok=True)
            for name in ("result.json", "runlog.npz"):
                shutil.copy2(adv / name, dst / run_dir / "adv" / name)
    return len(keep)


def adversary_error(orig: RunLog, new: RunLog, offset: tuple[float, float]) -> float:
    """Largest distance between the adversary's recorded and replayed box centres over common steps; the
    replay runs on the re-imported net, whose frame is the original's shifted by that net's `offset`."""
    vid = str(orig.agent_ids[orig.role == ROLE_ADVERSARY][0])
    i, j = list(orig.agent_ids).index(vid), list(map(str, new.agent_ids)).index(vid)
    T = min(orig.num_steps, new.num_steps)
    d = np.hypot(orig.x[:T, i] - (new.x[:T, j] - offset[0]), orig.y[:T, i] - (new.y[:T, j] - offset[1]))
    return float(np.nanmax(d))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", default="/work/bench/lib/fast")
    ap.add_argument("--scenes", default="combined-*")
    ap.add_argument("--planners", default="idm,diffusion-dit")
    ap.add_argument("--limit", type=int, default=None, help="the first N matching rows only")
    ap.add_argument("--work", default=None, help="scratch directory (default: a temporary one)")
    args = ap.parse_args()
    work = Path(args.work or tempfile.mkdtemp(prefix="scenario-roundtrip-"))
    t0 = time.perf_counter()
    n = copy_store(Path(args.store), work / "store", args.scenes, set(args.planners.split(",")), args.limit)
    exported = export_store(work / "store", "all", "all")
    t_export = time.perf_counter() - t0
    print(f"{n} job(s) copied, {len(exported)} Adv run(s) exported in {t_export:.0f} s to {work / 'store'}")
    rows = []
    for run, ex in exported:
        xsd = schema_errors(ex.xosc, OSC_XSD, engine="lxml")
        odr = schema_errors(ex.xodr, ODR_XSD, engine="lxml")
        tic = time.perf_counter()
        replay = run_setup(RunSetup(ScriptWorld.of(ex.xosc), run.planner, progress=False, desc="scenario"),
                           work / "replays", name=f"{run.job}-{run.planner}", stamp=False)
        orig = RunLog.load(run.run_dir / "runlog.npz")
        orig_fault = bool(json.loads((run.run_dir / "result.json").read_text())["metrics"]["at_fault_collisions"])
        new_fault = bool(replay.result["metrics"]["at_fault_collisions"])
        row = {"job": run.job, "scenario": run.scenario, "planner": run.planner, "xosc_valid": not xsd,
               "xodr_valid": not odr, "orig_at_fault": orig_fault, "replay_at_fault": new_fault,
               "adv_err_m": adversary_error(orig, replay.log, replay.result["config"]["net_offset"]), "entities": len(ex.entities),
               "replay_s": time.perf_counter() - tic}
        rows.append(row)
        print(json.dumps(row), flush=True)
    agree = [r["orig_at_fault"] == r["replay_at_fault"] for r in rows]
    errs = np.array([r["adv_err_m"] for r in rows])
    print(f"\nscenario export round trip ({args.scenes}, {args.planners}, --background all): {len(rows)} runs")
    print(f"  xosc valid (OpenSCENARIO 1.2 XSD): {sum(r['xosc_valid'] for r in rows)}/{len(rows)}; "
          f"xodr valid (OpenDRIVE 1.7 core XSD): {sum(r['xodr_valid'] for r in rows)}/{len(rows)}")
    for p in sorted({r["planner"] for r in rows}):
        sub = [r for r in rows if r["planner"] == p]
        print(f"  {p}: outcome agrees {sum(r['orig_at_fault'] == r['replay_at_fault'] for r in sub)}/{len(sub)}, "
              f"at-fault original {sum(r['orig_at_fault'] for r in sub)}, replay {sum(r['replay_at_fault'] for r in sub)}")
    print(f"  outcome agreement: {100.0 * np.mean(agree):.1f} % ({sum(agree)}/{len(rows)})")
    print(f"  adversary position error: max {errs.max():.4f} m, mean of per-run max {errs.mean():.4f} m")
    print(f"  wall: {time.perf_counter() - t0:.0f} s")
    return 0 if np.mean(agree) >= 0.9 and errs.max() <= 0.2 else 1


if __name__ == "__main__":
    sys.exit(main())
