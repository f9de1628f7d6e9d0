"""The stress jobs of a store as the HTML report needs them: each record with its hash, its run directory
and its place in the site, and the gallery entries (Adv runs with a fault) picked from them.

Records come from `scenarios.stress.table.records_from_rows`, the same function the text report reads the
store with, one row at a time so each keeps its hash; nothing here computes a table figure.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from ..stress.table import records_from_rows

MODE_DIRS = {"no_adv": "no-adv", "adv": "adv"}
MODE_LABELS = {"no_adv": "No-Adv", "adv": "Adv"}


@dataclass
class Job:
    """One stress job: its record (as the tables see it), where its runs are and where its page goes."""

    hash: str
    record: dict
    run_dir: Path | None

    @property
    def key(self) -> str:
        return self.hash[:16]

    @property
    def page(self) -> str:
        return f"jobs/{self.key}.html"

    @property
    def status(self) -> str:
        return "failed" if "error" in self.record else "skipped" if "skipped" in self.record else "done"

    def mode_dir(self, mode: str) -> Path | None:
        """The run directory of one mode, when it is on disk."""
        if self.run_dir is None or mode not in self.record:
            return None
        path = self.run_dir / self.record[mode].get("run", MODE_DIRS[mode])
        return path if (path / "result.json").is_file() and (path / "runlog.npz").is_file() else None


@dataclass
class Fault:
    """A gallery entry: an Adv run where the ego (`who` = "ego") or the adversary was at fault."""

    job: Job
    who: str
    t: float | None  # the first at-fault collision's time (s)
    kind: str  # its collision type (nuPlan's: active-front, stopped-track, ...)
    other: str  # the vehicle it was with
    media: dict = field(default_factory=dict)  # filled by the site: {"src": ..., "kind": "gif"|"png"}
    ttc: str = "-"  # the Adv run's min TTC, as shown
    realism: str = "-"  # the adversary's realism deviation (floor), as shown


def load_jobs(rows: list[dict], store) -> list[Job]:
    """The store's stress rows as Jobs, in store order (nominal rows are left out)."""
    jobs = []
    for row in rows:
        recs = records_from_rows([row])
        if recs:
            jobs.append(Job(row["config_hash"], recs[0], store.resolve(row["run_dir"])))
    return jobs


def _first(collisions: list[dict]) -> dict | None:
    timed = [c for c in collisions if isinstance(c.get("t"), (int, float)) and math.isfinite(c["t"])]
    return min(timed, key=lambda c: c["t"]) if timed else (collisions[0] if collisions else None)


def faults(jobs: list[Job], results: dict[str, dict]) -> list[Fault]:
    """Every Adv run whose ego was at fault, then every one whose adversary was (a run can be both).
    `results[job.key]` is the Adv run's result.json (its at-fault collisions give the ego's time and type)."""
    ego, adv = [], []
    for job in jobs:
        run = job.record.get("adv")
        if not run:
            continue
        if run.get("ego_at_fault"):
            c = _first((results.get(job.key, {}).get("metrics") or {}).get("at_fault_collisions") or []) or {}
            ego.append(Fault(job, "ego", c.get("t"), str(c.get("type", "?")), str(c.get("track_id", "?"))))
        if run.get("adversary_at_fault"):
            own = [c for c in (run.get("adversary_collisions") or {}).get("collisions", []) if c.get("at_fault")]
            c = _first(own) or {}
            adv.append(Fault(job, "adversary", c.get("t"), str(c.get("adversary_view_type") or c.get("type", "?")),
                             str(c.get("track_id", "?"))))
    return ego + adv
