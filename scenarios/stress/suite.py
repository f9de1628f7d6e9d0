"""The stress suite: planners x scenes x {No-Adv, Adv}, in worker processes, resumable, as the paper's Table 2.

Every finished (scenario, seed, planner) is appended to OUT/stress.jsonl at once, so an interrupted
suite resumes where it stopped and nothing computed is lost; run directories land under OUT/runs.
"""
from __future__ import annotations

import json
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from networks.errors import UserError

from ..metrics import pooled_deviation
from .runner import planner_label
from .spec import StressScenario

RECORDS = "stress.jsonl"


@dataclass
class SuiteOptions:
    planners: list[str]
    scenarios: list[StressScenario]
    seeds: list[int]
    out: Path
    workers: int = 2
    progress: bool = True
    duration: float | None = None  # overrides every scenario's duration when set
    guidance: str | None = None  # [guidance] TOML for the ego planner (diffusion planners)
    jobs: list[tuple[StressScenario, str]] = field(default_factory=list, init=False)

    def __post_init__(self) -> None:
        for scn in self.scenarios:
            for seed in self.seeds:
                s = scn.with_seed(seed)
                if self.duration is not None:
                    s = s.with_duration(self.duration)
                self.jobs.extend((s, p) for p in self.planners)


def job_key(scenario: str, seed: int, planner: str) -> str:
    return f"{scenario}|{seed}|{planner}"


def read_records(out: Path) -> list[dict]:
    path = Path(out) / RECORDS
    if not path.is_file():
        return []
    records = []
    for line in path.read_text().splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:  # a line cut by an interrupted write: that job runs again
            continue
    return records


def latest_records(out: Path) -> list[dict]:
    """Every job's newest record in the store (a failed job that ran again later keeps only its rerun)."""
    latest: dict[str, dict] = {}
    for r in read_records(out):
        latest[job_key(r["scenario"], r["seed"], r["planner"])] = r
    return list(latest.values())


def _work(job: tuple[StressScenario, str, str, str | None]) -> dict:
    scn, planner, runs, guidance = job
    from .runner import run_scene  # in the worker: libsumo runs one simulation per process

    try:
        return run_scene(scn, planner, runs, guidance=guidance)
    except UserError:
        raise
    except Exception as err:  # one broken scene must not end the suite; it is recorded and retried next time
        return {"scenario": scn.name, "kind": scn.kind, "seed": scn.scene.seed, "planner": planner,
                "error": f"{type(err).__name__}: {err}"}


def run_suite(opts: SuiteOptions) -> list[dict]:
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    done = {job_key(r["scenario"], r["seed"], r["planner"]): r for r in read_records(out) if "error" not in r}

    def key(s: StressScenario, p: str) -> str:
        return job_key(s.name, s.scene.seed, planner_label(p, opts.guidance))

    todo = [(s, p, str(out / "runs"), opts.guidance) for s, p in opts.jobs if key(s, p) not in done]
    records = [done[key(s, p)] for s, p in opts.jobs if key(s, p) in done]
    bar = tqdm(total=len(opts.jobs), initial=len(records), desc="stress", unit="scene", disable=not opts.progress)
    with open(out / RECORDS, "a") as sink:
        try:
            for rec in _results(todo, opts.workers):
                sink.write(json.dumps(rec) + "\n")
                sink.flush()
                records.append(rec)
                bar.update(1)
                bar.set_postfix_str(f"{rec['scenario']} s{rec['seed']} {rec['planner']}")
        finally:
            bar.close()
    return records


def _results(todo: list, workers: int):
    """Records as jobs finish, each in a fresh process (libsumo: one simulation per process).

    A worker that dies (a crash inside SUMO) breaks the pool and every job in flight with it: those run
    again one by one, each alone in its own pool, where a job that still kills its process is recorded as
    failed (it runs again on the next resume) instead of hanging the suite or taking the records with it.
    """
    ctx = mp.get_context("spawn")
    broken = list(todo)
    if workers > 1 and len(todo) > 1:
        broken = []
        with ProcessPoolExecutor(min(workers, len(todo)), mp_context=ctx, max_tasks_per_child=1) as pool:
            futures = {pool.submit(_work, job): job for job in todo}
            for fut in as_completed(futures):
                try:
                    yield fut.result()
                except BrokenProcessPool:
                    broken.append(futures[fut])
    for job in broken:
        yield _alone(job, ctx)


def _alone(job: tuple, ctx) -> dict:
    with ProcessPoolExecutor(1, mp_context=ctx, max_tasks_per_child=1) as pool:
        try:
            return pool.submit(_work, job).result()
        except BrokenProcessPool:
            scn, planner, _, guidance = job
            return {"scenario": scn.name, "kind": scn.kind, "seed": scn.scene.seed,
                    "planner": planner_label(planner, guidance), "error": "the worker process died"}


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else float("nan")


def summarise(records: list[dict]) -> dict:
    """Per planner and mode: mean score, % TTC in bound, % ego-at-fault, % comfortable; for Adv also the
    realism deviation (mean over scenes; `realism_pooled`: all its terms, from the scene-averaged histograms)
    and the adversary's own at-fault collisions. Scenes skipped or failed are counted."""
    out: dict = {}
    for planner in dict.fromkeys(r["planner"] for r in records):
        mine = [r for r in records if r["planner"] == planner]
        ran = [r for r in mine if "adv" in r]
        row = {"scenes": len(ran), "skipped": sum("skipped" in r for r in mine),
               "errors": sum("error" in r for r in mine)}
        for mode in ("no_adv", "adv"):
            runs = [r[mode] for r in ran]
            m = {"score": _mean([x["score"] for x in runs]),
                 "score_std": float(np.std([x["score"] for x in runs])) if runs else float("nan"),
                 "ttc_in_bound_pct": 100 * _mean([x["ttc_in_bound"] for x in runs]),
                 "ego_at_fault_pct": 100 * _mean([x["ego_at_fault"] for x in runs]),
                 "comfort_pct": 100 * _mean([x["comfortable"] for x in runs])}
            if mode == "adv":
                real = [x["realism"] for x in runs if x.get("realism")]
                m["realism"] = _mean([x["mean"] for x in real if np.isfinite(x["mean"])])
                m["realism_with_speed"] = _mean([x["mean_with_speed"] for x in real if np.isfinite(x["mean_with_speed"])])
                hists = [(x["realism_hist"]["adversary"], x["realism_hist"]["reference"]) for x in runs if "realism_hist" in x]
                m["realism_pooled"] = pooled_deviation(hists) if hists else None
                m["adversary_at_fault_pct"] = 100 * _mean([x.get("adversary_at_fault", False) for x in runs])
            row[mode] = m
        out[planner] = row
    return out


def by_kind(records: list[dict]) -> dict[str, dict]:
    """The same summary per scenario kind (cut_in, lead_brake, combined, intersection)."""
    return {kind: summarise([r for r in records if r["kind"] == kind]) for kind in dict.fromkeys(r["kind"] for r in records)}


def format_table(summary: dict, title: str = "") -> str:
    """The layout of the paper's Table 2: planners x {No-Adv, Adv}."""
    head = (f"{'planner':<18} {'mode':<7} {'score':>13} {'TTC in bound':>13} {'ego at-fault':>13} "
            f"{'comfort':>8} {'realism':>8} {'pooled':>7} {'adv at-fault':>13}")
    lines = ([title] if title else []) + [head, "-" * len(head)]
    for planner, row in summary.items():
        for mode, label in (("no_adv", "No-Adv"), ("adv", "Adv")):
            m = row[mode]
            real = f"{m['realism']:.2f}" if mode == "adv" and np.isfinite(m.get("realism", np.nan)) else "-"
            pooled = f"{m['realism_pooled']['mean']:.2f}" if mode == "adv" and m.get("realism_pooled") else "-"
            adv = f"{m['adversary_at_fault_pct']:.0f} %" if mode == "adv" and row["scenes"] else "-"
            lines.append(f"{planner:<18} {label:<7} {m['score']:>6.2f} +-{m['score_std']:>5.2f} "
                         f"{m['ttc_in_bound_pct']:>11.0f} % {m['ego_at_fault_pct']:>11.0f} % {m['comfort_pct']:>6.0f} % "
                         f"{real:>8} {pooled:>7} {adv:>13}")
        lines.append(f"{'':<18} scenes {row['scenes']}, skipped (no candidate) {row['skipped']}"
                     + (f", failed {row['errors']}" if row["errors"] else ""))
    return "\n".join(lines)
