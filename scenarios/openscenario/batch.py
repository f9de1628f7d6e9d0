"""`stress --export`: the Adv runs of a batch store written as scenarios, read from the store (no re-run).

Which runs: every Adv run whose ego ended in an at-fault collision (the store row's summary
`adv.ego_at_fault`), or every Adv run (`all`). Each goes to OUT/scenarios/<job hash16>/.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..batch.store import ResultStore
from .export import NEAR_RADIUS_M, Exported, export_run

EXPORT_CHOICES = ("at-fault", "all")


@dataclass
class StoredAdv:
    """One Adv run on record."""

    job: str  # the job's run directory name (hash16)
    scenario: str
    planner: str
    run_dir: Path  # .../runs/<hash16>/adv
    ego_at_fault: bool


def stored_adv_runs(batch_dir: str | Path, which: str = "at-fault") -> list[StoredAdv]:
    """The store's finished stress jobs that have an Adv run directory, filtered by `which`."""
    out = []
    with ResultStore(batch_dir, create=False) as store:
        for row in store.rows("done"):
            run = store.resolve(row["run_dir"])
            if run is None or not (run / "adv" / "result.json").is_file():
                continue  # a nominal job, or one whose files are gone
            fault = bool(row["summary"].get("adv.ego_at_fault"))
            if which == "all" or fault:
                out.append(StoredAdv(run.name, row["scenario"], row["planner"], run / "adv", fault))
    return out


def export_store(batch_dir: str | Path, which: str = "at-fault", background: str = "near",
                 radius: float = NEAR_RADIUS_M) -> list[tuple[StoredAdv, Exported]]:
    """Export the chosen Adv runs into BATCH/scenarios/<job>/ (xosc + xodr each)."""
    base = Path(batch_dir) / "scenarios"
    return [(r, export_run(r.run_dir, base / r.job, background, radius))
            for r in stored_adv_runs(batch_dir, which)]
