"""The paper's Table 2 from a batch store: planners x {No-Adv, Adv}, overall, per kind and per varied factor.

A stress job's record (scenarios.stress.runner.run_scene) is kept whole in its store row (`summary.record`)
beside flat columns for the generic report; everything here is recomputed from the store, so a table of a
half-finished or resumed batch is as valid as one of a complete batch.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..metrics import pooled_deviation
from ..stats import ci95

MODES = ("no_adv", "adv")
RUN_COLUMNS = ("score", "ttc_in_bound", "ego_at_fault", "comfortable", "collided", "adversary_at_fault", "red_light")
REALISM = ("realism", "realism_floor", "realism_network", "realism_floor_network")  # headline, its floor, network
NOT_VARIED = {"scenario", "planner", "guidance", "seed", "net.kind", "tm.model", "stress_kind"}


def stress_summary(record: dict) -> dict:
    """A job's store row: flat columns (mode.metric, the score drop) and the whole record."""
    out: dict = {"stress_kind": record["kind"], "adversary": record["selection"]["vehicle"],
                 "skipped": record.get("skipped"), "record": record}
    for mode in MODES:
        if mode in record:
            out.update({f"{mode}.{k}": record[mode][k] for k in RUN_COLUMNS if k in record[mode]})
    if "adv" in record:
        for key in REALISM:
            out[f"adv.{key}"] = (record["adv"].get(key) or {}).get("mean")
        out["adv.controlled_s"] = record["adv"].get("controlled_s")
        out["score_drop"] = record["no_adv"]["score"] - record["adv"]["score"]
    return out


def records_from_rows(rows: list[dict], only: set[str] | None = None) -> list[dict]:
    """Stress records of the store's rows (those with a hash in `only`, when given), each with its factors
    (`factors`); failed jobs as error records."""
    from .runner import planner_label

    out = []
    for r in rows:
        f = r["factors"]
        if "stress_kind" not in f or (only is not None and r["config_hash"] not in only):
            continue  # a nominal row, or another grid's
        label = planner_label(f["planner"], f.get("guidance"))
        if r["status"] == "failed":
            rec = {"scenario": f["scenario"], "kind": f["stress_kind"], "seed": f.get("seed"), "planner": label,
                   "error": r["error"], "error_kind": r["error_kind"]}
        else:
            rec = dict(r["summary"]["record"])
            rec["planner"] = label
        rec["factors"] = f
        out.append(rec)
    return out


def _pct(values: list) -> float:
    return 100.0 * float(np.mean(values)) if values else math.nan


def summarise(records: list[dict]) -> dict:
    """Per planner and mode: mean score with its 95 % CI over scenes, % TTC in bound, % ego-at-fault,
    % comfortable; for Adv also the realism deviation over the adversary's controlled window (mean over
    scenes, against the local and the network reference, each beside its noise floor; `realism_pooled`:
    all its terms, from the scene-averaged histograms), the mean controlled seconds and the adversary's
    own at-fault collisions. Scenes skipped or failed are counted."""
    out: dict = {}
    for planner in dict.fromkeys(r["planner"] for r in records):
        mine = [r for r in records if r["planner"] == planner]
        ran = [r for r in mine if "adv" in r]
        row = {"scenes": len(ran), "skipped": sum("skipped" in r for r in mine),
               "errors": sum("error" in r for r in mine)}
        for mode in MODES:
            runs = [r[mode] for r in ran]
            n, mean, half = ci95(x["score"] for x in runs)
            m = {"score": mean, "score_ci95": half,
                 "score_std": float(np.std([x["score"] for x in runs])) if runs else math.nan,
                 "ttc_in_bound_pct": _pct([x["ttc_in_bound"] for x in runs]),
                 "ego_at_fault_pct": _pct([x["ego_at_fault"] for x in runs]),
                 "comfort_pct": _pct([x["comfortable"] for x in runs]),
                 # runs that crossed a stop line on red, of those on a network with lights
                 "red_light_pct": _pct([x["red_light"] for x in runs if "red_light" in x])}
            if mode == "adv":
                for key in REALISM:  # means over scenes; NaN/None dropped
                    m[key] = ci95(x[key]["mean"] for x in runs if x.get(key))[1]
                m["controlled_s"] = ci95(x["controlled_s"] for x in runs if "controlled_s" in x)[1]
                hists = [(x["realism_hist"]["adversary"], x["realism_hist"]["reference"]) for x in runs
                         if "realism_hist" in x]
                m["realism_pooled"] = pooled_deviation(hists) if hists else None
                m["adversary_at_fault_pct"] = _pct([x.get("adversary_at_fault", False) for x in runs])
            row[mode] = m
        out[planner] = row
    return out


def by_kind(records: list[dict]) -> dict[str, dict]:
    """The same summary per scenario kind (cut_in, lead_brake, combined, intersection)."""
    return {kind: summarise([r for r in records if r["kind"] == kind]) for kind in dict.fromkeys(r["kind"] for r in records)}


def varied_factors(records: list[dict]) -> list[str]:
    """Factors (traffic model, network, density, ...) the grid varied: more than one level within a scene
    (scenes that merely differ in their own values do not make a factor varied)."""
    names = dict.fromkeys(k for r in records for k in r.get("factors", {}) if k not in NOT_VARIED)
    scenes = {r["scenario"] for r in records}
    return [k for k in names if any(len({str(r["factors"].get(k)) for r in records if r["scenario"] == s}) > 1
                                    for s in scenes)]


def by_factor(records: list[dict], factor: str) -> dict[str, dict]:
    """The summary per level of one factor."""
    levels = dict.fromkeys(str(r["factors"].get(factor)) for r in records)
    return {lv: summarise([r for r in records if str(r["factors"].get(factor)) == lv]) for lv in levels}


def row_cells(row: dict, mode: str) -> dict[str, str]:
    """One table row's figures as text, unpadded (score, its CI half-width, percentages without the sign,
    realism with its floor, ...): what format_table prints and the HTML report shows, so the two agree."""
    m = row[mode]
    adv_mode = mode == "adv"
    return {"score": f"{m['score']:.2f}",
            "ci": f"{m['score_ci95']:.2f}" if np.isfinite(m["score_ci95"]) else "",
            "ttc": f"{m['ttc_in_bound_pct']:.0f}", "ego_at_fault": f"{m['ego_at_fault_pct']:.0f}",
            "comfort": f"{m['comfort_pct']:.0f}",
            "realism": _with_floor(m.get("realism"), m.get("realism_floor")) if adv_mode else "-",
            "network": _with_floor(m.get("realism_network"), m.get("realism_floor_network")) if adv_mode else "-",
            "pooled": f"{m['realism_pooled']['mean']:.2f}" if adv_mode and m.get("realism_pooled") else "-",
            "ctrl": _num(m.get("controlled_s"), 1) if adv_mode else "-",
            "adv_at_fault": f"{m['adversary_at_fault_pct']:.0f} %" if adv_mode and row["scenes"] else "-",
            "red_light": _num(m.get("red_light_pct"), 0)}


def format_table(summary: dict, title: str = "") -> str:
    """The layout of the paper's Table 2: planners x {No-Adv, Adv}; score as mean +- 95 % CI half-width."""
    head = (f"{'planner':<18} {'mode':<7} {'score (95% CI)':>15} {'TTC in bound':>13} {'ego at-fault':>13} "
            f"{'comfort':>8} {'realism (floor)':>15} {'network (floor)':>15} {'pooled':>7} {'ctrl s':>6} "
            f"{'adv at-fault':>13}")
    lights = any(np.isfinite(row[mode].get("red_light_pct", math.nan)) for row in summary.values() for mode in MODES)
    if lights:  # a column only where some network has traffic lights
        head += f" {'red light':>9}"
    lines = ([title] if title else []) + [head, "-" * len(head)]
    for planner, row in summary.items():
        for mode, label in (("no_adv", "No-Adv"), ("adv", "Adv")):
            c = row_cells(row, mode)
            ci = f"+-{c['ci']:>5}" if c["ci"] else " " * 7
            lines.append(f"{planner:<18} {label:<7} {c['score']:>7} {ci} "
                         f"{c['ttc']:>11} % {c['ego_at_fault']:>11} % {c['comfort']:>6} % "
                         f"{c['realism']:>15} {c['network']:>15} {c['pooled']:>7} {c['ctrl']:>6} {c['adv_at_fault']:>13}"
                         + (f" {c['red_light'] + (' %' if c['red_light'] != '-' else ''):>9}" if lights else ""))
        lines.append(f"{'':<18} scenes {row['scenes']}, skipped (no candidate) {row['skipped']}"
                     + (f", failed {row['errors']}" if row["errors"] else ""))
    return "\n".join(lines)


def _num(x, digits: int = 2) -> str:
    return f"{x:.{digits}f}" if x is not None and np.isfinite(x) else "-"


def _with_floor(value, floor) -> str:
    """`adversary (floor)`: the realism figure beside the same statistic for nominal SUMO vehicles."""
    if value is None or not np.isfinite(value):
        return "-"
    return f"{value:.2f} ({_num(floor)})"


def stress_report(records: list[dict], title: str) -> tuple[str, dict]:
    """Table 2 overall, per kind and per varied factor (text), and the same numbers as one dict."""
    summary = summarise(records)
    kinds = by_kind(records)
    sections = [format_table(summary, title)]
    sections += [format_table(s, f"kind {k}") for k, s in kinds.items()] if len(kinds) > 1 else []
    factors = {}
    for factor in varied_factors(records):
        factors[factor] = by_factor(records, factor)
        sections += [format_table(s, f"{factor} = {level}") for level, s in factors[factor].items()]
    return "\n\n".join(sections), {"all": summary, "by_kind": kinds, "by_factor": factors}


def load_records(results: str | Path, only: set[str] | None = None) -> list[dict]:
    """The stress records of a batch directory or store (of the jobs in `only`, when given)."""
    from ..batch.store import ResultStore

    with ResultStore(results, create=False) as store:
        return records_from_rows(store.rows(), only)
