"""Reports from a results store: per-factor tables with mean and 95 % CI, CSV/Parquet, PNG plots.

Everything is recomputed from the store (nothing is cached between batch and report), so a report
of a half-finished or resumed batch is as valid as one of a complete batch. Seeds are replicates:
they are what the confidence intervals are over, never a factor of their own.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..stats import ci95
from .store import ResultStore

METRICS = ("score", "at_fault_collisions", "collisions", "min_ttc", "ego_progress_m", "planner_faults")
RUN_COLUMNS = ("config_hash", "grid", "status", "error_kind", "error", "run_dir", "result_path", "log_path",
               "fcd_path", "wall_s", "worker", "attempts", "finished_at")
NOT_FACTORS = {"seed", "net.kind", "tm.model"}  # replicates, and columns another factor already implies


def load_runs(results: str | Path) -> pd.DataFrame:
    """One row per run: run columns, factor columns, metric columns (flat)."""
    with ResultStore(results, create=False) as store:
        rows = store.rows()
        records = []
        for r in rows:
            rec = {k: r[k] for k in RUN_COLUMNS}
            for key in ("run_dir", "result_path", "log_path", "fcd_path"):
                p = store.resolve(r[key])
                rec[key] = str(p) if p else None
            rec.update(r["factors"])
            rec.update({k: v for k, v in r["summary"].items() if not isinstance(v, (dict, list))})
            records.append(rec)
    return pd.DataFrame.from_records(records)


def factor_columns(df: pd.DataFrame) -> list[str]:
    """Factor columns that vary among the finished runs, in the grid's order."""
    order = ["scenario", "planner", "network", "traffic_model", "lane_change", "duration", "density", "flow",
             "ego_start", "ego_lane", "ego_speed"]
    extra = sorted(c for c in df.columns if c.startswith(("net.", "tm.")))
    out = []
    for c in order + extra:
        if c in df.columns and c not in NOT_FACTORS and df[c].astype(str).nunique(dropna=False) > 1:
            out.append(c)
    return out


def summarise_by(df: pd.DataFrame, factor: str, metrics=METRICS) -> pd.DataFrame:
    """Mean and 95 % CI of each metric per level of `factor` (and per planner, when that varies)."""
    keys = [factor] if factor == "planner" or df["planner"].nunique() < 2 else ["planner", factor]
    done = df[df["status"] == "done"]
    rows = []
    for level, all_group in df.groupby(keys, dropna=False, sort=True):
        level = level if isinstance(level, tuple) else (level,)
        group = done.loc[done.index.intersection(all_group.index)]
        row = dict(zip(keys, level))
        row.update({"runs": len(all_group), "failed": int((all_group["status"] == "failed").sum())})
        for m in metrics:
            if m not in group.columns:
                continue
            n, mean, half = ci95(group[m])
            row.update({f"{m}_mean": mean, f"{m}_ci95": half, f"{m}_n": n})
        rows.append(row)
    return pd.DataFrame(rows)


def _fmt(mean: float, half: float, digits: int) -> str:
    if not math.isfinite(mean):
        return "-"
    return f"{mean:.{digits}f}" + (f" ± {half:.{digits}f}" if math.isfinite(half) else "")


def text_table(table: pd.DataFrame, factor: str, metrics=("score", "at_fault_collisions", "min_ttc")) -> str:
    """A fixed-width table: one line per level, 'mean ± CI' per metric."""
    keys = [c for c in ("planner", factor) if c in table.columns]
    keys = list(dict.fromkeys(keys))
    head = keys + ["runs", "failed"] + [m for m in metrics if f"{m}_mean" in table.columns]
    digits = {"score": 3, "at_fault_collisions": 2, "collisions": 2, "min_ttc": 2, "ego_progress_m": 1}
    lines = []
    for _, r in table.iterrows():
        cells = [_label(r[k]) for k in keys] + [str(int(r["runs"])), str(int(r["failed"]))]
        cells += [_fmt(r[f"{m}_mean"], r[f"{m}_ci95"], digits.get(m, 2)) for m in head[len(keys) + 2:]]
        lines.append(cells)
    widths = [max(len(h), *(len(c[i]) for c in lines)) for i, h in enumerate(head)] if lines else [len(h) for h in head]
    out = ["  ".join(h.ljust(w) for h, w in zip(head, widths)), "  ".join("-" * w for w in widths)]
    out += ["  ".join(c.ljust(w) for c, w in zip(cells, widths)) for cells in lines]
    return "\n".join(out)


@dataclass
class Report:
    out: Path
    runs: int
    done: int
    failed: int
    factors: list[str]
    text: str
    files: list[Path] = field(default_factory=list)


def _plot(table: pd.DataFrame, factor: str, path: Path, metric: str = "score") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.0), dpi=110)
    planners = table["planner"].unique() if "planner" in table.columns and factor != "planner" else [None]
    numeric = pd.api.types.is_numeric_dtype(table[factor]) and not pd.api.types.is_bool_dtype(table[factor])
    levels = list(dict.fromkeys(_label(v) for v in table[factor]))
    width = 0.8 / len(planners)
    for k, planner in enumerate(planners):
        t = table if planner is None else table[table["planner"] == planner]
        label = planner or None
        yerr = t[f"{metric}_ci95"].fillna(0.0).to_numpy()
        if numeric:
            t = t.sort_values(factor)
            ax.errorbar(t[factor].to_numpy(float), t[f"{metric}_mean"], yerr=t[f"{metric}_ci95"].fillna(0.0),
                        marker="o", capsize=4, label=label)
        else:
            x = np.array([levels.index(_label(v)) for v in t[factor]]) + (k - (len(planners) - 1) / 2) * width
            ax.bar(x, t[f"{metric}_mean"], width=width, yerr=yerr, capsize=4, label=label)
    if not numeric:
        ax.set_xticks(range(len(levels)), levels, rotation=20 if max(map(len, levels)) > 8 else 0, ha="right"
                      if max(map(len, levels)) > 8 else "center")
    ax.set_xlabel(factor)
    ax.set_ylabel(f"{metric} (mean, 95 % CI)")
    ax.set_title(f"{metric} by {factor}")
    if metric == "score":
        ax.set_ylim(0.0, 1.05)
    if planners[0] is not None:
        ax.legend(title="planner", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def build_report(results: str | Path, out: str | Path | None = None) -> Report:
    """Tables, exports and plots of a store into `out` (default: <batch dir>/report)."""
    from .store import store_path

    store = store_path(results)
    df = load_runs(store)
    out = Path(out) if out else store.parent / "report"
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "runs.csv", out / "runs.parquet"]
    df.to_csv(files[0], index=False)
    _to_parquet(df, files[1])
    n_done = int((df["status"] == "done").sum()) if len(df) else 0
    n_failed = int((df["status"] == "failed").sum()) if len(df) else 0
    nominal = df[df["stress_kind"].isna()] if "stress_kind" in df.columns else df  # stress jobs: Table 2 below
    factors = factor_columns(nominal) if len(nominal) else []
    if len(nominal) and not factors:
        factors = ["planner"]
    skipped = len(df) - n_done - n_failed
    sections = [f"{len(df)} jobs in {store}: {n_done} done, " + (f"{skipped} skipped (no adversary candidate), "
                                                                if skipped else "") + f"{n_failed} failed"]
    if n_failed:
        kinds = df.loc[df["status"] == "failed", "error_kind"].value_counts()
        sections[0] += " (" + ", ".join(f"{k}: {v}" for k, v in kinds.items()) + ")"
    long_tables = []
    for factor in factors:
        table = summarise_by(nominal, factor)
        path = out / f"by_{_safe(factor)}.csv"
        table.to_csv(path, index=False)
        files.append(path)
        long_tables.append(table.assign(factor=factor).rename(columns={factor: "level"}).astype({"level": str}))
        sections.append(f"\nby {factor}\n" + text_table(table, factor))
        if (nominal["status"] == "done").any() and (factor in ("traffic_model", "network") or factor.startswith(("net.", "tm."))
                       or factor == "planner"):
            files.append(_plot(table, factor, out / f"score_by_{_safe(factor)}.png"))
    if long_tables:
        path = out / "summary.parquet"
        _to_parquet(pd.concat(long_tables, ignore_index=True), path)
        files.append(path)
    stress = _stress_section(store, out, files)
    text = "\n".join(sections + ([stress] if stress else []))
    (out / "report.txt").write_text(text + "\n")
    files.append(out / "report.txt")
    return Report(out, len(df), n_done, n_failed, factors, text, files)


def _stress_section(store: Path, out: Path, files: list[Path]) -> str:
    """The stress jobs' Table 2 (overall, per kind, per varied factor), when the store has any."""
    import json

    from scenarios.stress.table import load_records, stress_report

    records = load_records(store)
    if not records:
        return ""
    text, numbers = stress_report(records, f"stress: {len(records)} job(s), Table 2 layout")
    for name, body in (("stress_table.txt", text + "\n"), ("stress_summary.json", json.dumps(numbers, indent=2,
                                                                                               default=float))):
        (out / name).write_text(body)
        files.append(out / name)
    return "\n" + text


def _to_parquet(df: pd.DataFrame, path: Path) -> None:
    """Mixed-type columns (a factor that is a number in one row, text in another) as text."""
    frame = df.copy()
    for c in frame.columns:
        if frame[c].dtype == object:
            kinds = {type(v) for v in frame[c].dropna()}
            if len(kinds) > 1 or (kinds and not kinds <= {str}):
                frame[c] = frame[c].map(lambda v: None if v is None or (isinstance(v, float) and math.isnan(v))
                                        else str(v))
    frame.to_parquet(path, index=False)


def _label(value) -> str:
    """A level as text; a missing one (the factor not set for that run) is the default."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "(default)"
    return str(value)


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in name)
