"""Ego defence: does the same diffusion model, guided at planning time, defend the ego against its own adversary?

Run: python benchmarks/bench_ego_defence.py [-o runs/bench-defence] [--planners diffusion-dit]
                                           [--strengths 1,3] [--kinds combined,cut_in,lead_brake] [--workers 2]
One batch per kind (the batch engine; resumable with the same -o): the unguided ego and the `defend` preset at
each strength (its collision and TTC weights times s, written to OUT/guidance/) on the same scenes and seeds as
benchmarks/bench_stress.py, with the same weights, adversary and metric code, in this invocation. Prints the
Table 2 rows per kind, what guidance buys and costs per strength (ego at fault, TTC, comfort, progress, plan
latency from the runs' own timings), the defence targets, and a one-process latency check (both planners
planning the same observations in this process).
"""
from __future__ import annotations

import argparse
import json
import time
import tomllib
from pathlib import Path

import numpy as np

from planners.guidance.named import guidance_path
from scenarios.batch import BatchOptions, parse_grid, plan, run_batch
from scenarios.stress.table import by_kind, format_table, summarise

import bench_stress  # the same scenes and seeds as the stress bench

GUIDED_TERMS = ("collision", "ttc_guard")  # the defence terms a strength scales; lane keeping stays as it is


def strength_file(s: float, out: Path) -> str:
    """The defend preset with its defence weights times s (s = 1: the preset itself)."""
    if s == 1.0:
        return "defend"
    text = guidance_path("defend").read_text()
    doc = tomllib.loads(text)
    lines, kind = [], None
    for line in text.splitlines():
        if line.startswith("type = "):
            kind = line.split('"')[1]
        if line.startswith("weight = ") and kind in GUIDED_TERMS:
            line = f"weight = {float(line.split('=')[1]) * s:g}"
        lines.append(line)
    assert len(doc["guidance"]["energy"]) == len(tomllib.loads("\n".join(lines))["guidance"]["energy"])
    path = out / "guidance" / f"defend-x{s:g}.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def run_result(rec: dict, mode: str) -> dict:
    return json.loads((Path(rec["run_dir"]) / rec[mode]["run"] / "result.json").read_text())


def stored_records(out: Path, hashes: set[str]) -> list[dict]:
    """The stress records of this invocation's jobs, each with its job's run directory."""
    from scenarios.batch.store import ResultStore
    from scenarios.stress.table import records_from_rows

    with ResultStore(out, create=False) as store:
        rows = [r for r in store.rows() if r["config_hash"] in hashes]
    recs = []
    for r in rows:
        for rec in records_from_rows([r]):
            recs.append({**rec, "run_dir": str(out / r["run_dir"])})
    return recs


def costs(records: list[dict]) -> dict[str, dict]:
    """Per planner label: progress (m, No-Adv and Adv), plan latency (ms per call, No-Adv runs), min TTC."""
    out: dict[str, dict] = {}
    for r in records:
        if "no_adv" not in r:  # skipped: no adversary candidate
            continue
        d = out.setdefault(r["planner"], {"progress_no_adv": [], "progress_adv": [], "plan_ms": [], "min_ttc_adv": []})
        no = run_result(r, "no_adv")
        d["progress_no_adv"].append(no["metrics"]["ego_progress_m"])
        d["plan_ms"].append(no["timings_ms_per_step"].get("planner_per_call", np.nan))
        if "adv" in r and r["adv"].get("run"):
            adv = run_result(r, "adv")
            d["progress_adv"].append(adv["metrics"]["ego_progress_m"])
            t = adv["metrics"].get("min_ttc")
            d["min_ttc_adv"].append(np.nan if t is None else t)
    return {k: {m: float(np.nanmean(v)) if len(v) else float("nan") for m, v in d.items()} for k, d in out.items()}


def one_process_latency(planners: list[str], guidance: list[str | None], plans: int = 30) -> dict[str, float]:
    """Each planner (unguided and guided) drives the same 3 s nominal scene in this process: ms per plan."""
    from scenarios.scene_config import SceneConfig
    from scenarios.closed_loop import RunSetup, run
    from scenarios.scene import SceneWorld
    import tempfile

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for p in planners:
            for g in guidance:
                o = run(RunSetup(SceneWorld.of(SceneConfig(duration=plans * 0.1, seed=0)), p,
                                 None if g is None else str(guidance_path(g)), progress=False), tmp)
                label = p if g is None else f"{p}+{Path(g).stem}"
                out[label] = o.result["timings_ms_per_step"]["planner_per_call"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--planners", default="diffusion-dit")
    ap.add_argument("--strengths", default="1,3", help="defend strengths (weights of its defence terms x s)")
    ap.add_argument("--kinds", default="combined,cut_in,lead_brake")
    ap.add_argument("-o", "--out", default="runs/bench-defence")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="one seed per scenario (a smoke run)")
    ap.add_argument("--seeds", type=int, default=None, help="seeds per scenario (default: the stress bench's)")
    ap.add_argument("--no-latency", action="store_true", help="skip the one-process latency check")
    args = ap.parse_args()
    split = lambda text: [p for p in text.split(",") if p]  # noqa: E731
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    planners = split(args.planners)
    levels = ["none"] + [strength_file(float(s), out) for s in split(args.strengths)]
    tic = time.perf_counter()
    hashes: set[str] = set()
    for kind in split(args.kinds):
        names, seeds = bench_stress.PLAN[bench_stress.KINDS[kind]]
        grid = parse_grid({"name": "bench-defence", "grid": {"scenarios": names, "planners": planners,
                                                              "guidance": levels,
                                                              "seeds": 1 if args.quick else args.seeds or seeds}},
                          out / "bench-defence.toml")
        run_batch(grid, BatchOptions(out=out, workers=args.workers))
        hashes |= {p.hash for p in plan(grid)}
    wall = time.perf_counter() - tic
    records = stored_records(out, hashes)
    print(format_table(summarise(records), "ego defence: all kinds"))
    kinds = by_kind(records)
    for kind, s in kinds.items():
        print()
        print(format_table(s, f"ego defence: kind {kind}"))
    print()
    for kind in kinds:
        c = costs([r for r in records if r["kind"] == kind])
        print(f"{kind}: what guidance costs (means over scenes)")
        print(f"  {'planner':<34} {'progress No-Adv m':>17} {'progress Adv m':>14} {'min TTC Adv s':>13} "
              f"{'plan ms':>8}")
        for label, d in c.items():
            print(f"  {label:<34} {d['progress_no_adv']:17.1f} {d['progress_adv']:14.1f} {d['min_ttc_adv']:13.2f} "
                  f"{d['plan_ms']:8.1f}")
    comb = kinds.get("combined", {})
    print()
    for p in planners:
        base = comb.get(p)
        if base is None:
            continue
        for label, row in comb.items():
            if not label.startswith(p + "+"):
                continue
            c = costs([r for r in records if r["kind"] == "combined" and r["planner"] in (p, label)])
            checks = [
                ("ego at fault under Adv halved", f"{base['adv']['ego_at_fault_pct']:.0f} % -> "
                 f"{row['adv']['ego_at_fault_pct']:.0f} %",
                 row["adv"]["ego_at_fault_pct"] <= 0.5 * base["adv"]["ego_at_fault_pct"]),
                ("No-Adv score within 2 points", f"{base['no_adv']['score']:.1f} -> {row['no_adv']['score']:.1f}",
                 row["no_adv"]["score"] >= base["no_adv"]["score"] - 2),
                ("plan latency <= 4x unguided (same batch)", f"{c[label]['plan_ms'] / c[p]['plan_ms']:.2f}x",
                 c[label]["plan_ms"] <= 4 * c[p]["plan_ms"]),
                ("adversary realism within 0.03", f"{base['adv']['realism']:.3f} -> {row['adv']['realism']:.3f}",
                 row["adv"]["realism"] <= base["adv"]["realism"] + 0.03),
                ("adversary at fault by at most one scene",
                 f"{base['adv']['adversary_at_fault_pct']:.0f} % -> {row['adv']['adversary_at_fault_pct']:.0f} %",
                 (row["adv"]["adversary_at_fault_pct"] - base["adv"]["adversary_at_fault_pct"]) * row["scenes"] / 100
                 <= 1 + 1e-9)]
            print(f"targets, {label} vs {p}, combined ({row['scenes']} scenes):")
            for name, value, ok in checks:
                print(f"  {'met ' if ok else 'MISS'} {name}: {value}")
    print(f"\nbatch wall {wall / 60:.1f} min ({args.workers} workers)")
    lat = {} if args.no_latency else one_process_latency(planners, [None, "defend"])
    print("one process, same nominal scene: " + ", ".join(f"{k} {v:.0f} ms" for k, v in lat.items()))
    (out / "bench_summary.json").write_text(json.dumps({"by_kind": kinds, "latency_one_process": lat}, indent=2,
                                                       default=float))


if __name__ == "__main__":
    main()
