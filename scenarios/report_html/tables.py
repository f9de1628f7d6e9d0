"""Table 2 sections for the site: the numbers of `scenarios.stress.table.stress_report` (the text report's
own function), each row's cells as `row_cells` formats them, and the jobs behind every row.

The sections are the text report's, in its order and with its titles (overall, per kind when there are
several, per level of each varied factor), so a reader can hold the page against `stress_table.txt`.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

from ..stress.table import row_cells, stress_report
from .jobs import MODE_LABELS, Job

COLUMNS = (("score", "score"), ("ttc", "TTC in bound %"), ("ego_at_fault", "ego at-fault %"),
           ("comfort", "comfort %"), ("realism", "realism (floor)"), ("network", "network (floor)"),
           ("pooled", "pooled"), ("ctrl", "ctrl s"), ("adv_at_fault", "adv at-fault"),
           ("red_light", "red light %"))  # '-' where no network of the row's runs has traffic lights


def visible_columns(sections: "list[Section]") -> tuple[tuple[str, str], ...]:
    """The columns to show: `red light %` only where some run's network has traffic lights (as the text table)."""
    lights = any(row.cells.get("red_light", "-") != "-" for sec in sections for row in sec.rows)
    return COLUMNS if lights else tuple(c for c in COLUMNS if c[0] != "red_light")


@dataclass
class Row:
    planner: str
    mode: str
    label: str
    cells: dict[str, str]
    link: str  # the page listing the runs behind the row (relative to the site root)
    jobs: list[Job] = field(default_factory=list)


@dataclass
class Section:
    title: str
    slug: str
    rows: list[Row]
    notes: dict[str, str]  # planner -> "scenes N, skipped M[, failed K]", as the text table's last line


def slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", text).strip("-").lower() or "x"


def _section(title: str, key: str, summary: dict, jobs: list[Job]) -> Section:
    rows, notes = [], {}
    for planner, row in summary.items():
        mine = [j for j in jobs if j.record["planner"] == planner]
        for mode in ("no_adv", "adv"):
            link = f"cells/{key}--{slug(planner)}--{mode}.html"
            rows.append(Row(planner, mode, MODE_LABELS[mode], row_cells(row, mode), link, mine))
        notes[planner] = (f"scenes {row['scenes']}, skipped (no candidate) {row['skipped']}"
                          + (f", failed {row['errors']}" if row["errors"] else ""))
    return Section(title, key, rows, notes)


def sections(jobs: list[Job], title: str) -> list[Section]:
    """Every Table 2 section of the jobs, with the text report's titles."""
    _, numbers = stress_report([j.record for j in jobs], title)
    out = [_section(title, "all", numbers["all"], jobs)]
    if len(numbers["by_kind"]) > 1:
        out += [_section(f"kind {k}", f"kind-{slug(k)}", s, [j for j in jobs if j.record["kind"] == k])
                for k, s in numbers["by_kind"].items()]
    for factor, levels in numbers["by_factor"].items():
        for level, s in levels.items():
            behind = [j for j in jobs if str(j.record["factors"].get(factor)) == level]
            out.append(_section(f"{factor} = {level}", f"{slug(factor)}-{slug(level)}", s, behind))
    seen: dict[str, int] = {}
    for sec in out:  # two levels may share a slug ("a/b", "a-b"): number the later ones
        n = seen[sec.slug] = seen.get(sec.slug, 0) + 1
        if n > 1:
            sec.slug = f"{sec.slug}-{n}"
            for row in sec.rows:
                row.link = f"cells/{sec.slug}--{slug(row.planner)}--{row.mode}.html"
    return out
