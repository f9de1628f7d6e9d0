"""`build_html_report`: the static site of a store's stress jobs (Table 2, plots, a gallery of faults, a
page per job), written next to the text report by the same `build_report` call.

Plain HTML and PNG/GIF, no script, no server, no CDN: `report/index.html` opens from the file system. The
text report (`scenarios.batch.report.build_report`) is built first, so its files and plots are there to
link; Table 2's figures come from `scenarios.stress.table` (see tables.py) and every render from
`scenarios.render` (see media.py).
"""
from __future__ import annotations

import json
import math
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from networks.files import load_json, write_text_atomic

from .histograms import realism_panels
from .jobs import MODE_LABELS, Fault, Job, faults, load_jobs
from .media import MediaTask, media_name, render_all
from .tables import sections, slug, visible_columns

TEMPLATES = Path(__file__).with_name("templates")
DEFAULT_MAX_GIFS = 40
TEXT_FILES = ("report.txt", "stress_table.txt", "stress_summary.json", "runs.csv")


@dataclass
class HtmlReport:
    """What was built: the index, the counts and the site's size."""

    out: Path
    index: Path
    jobs: int
    gallery: int
    gifs: int
    stills: int
    rendered: int  # renders drawn by this call (the rest came from the cache)
    size_bytes: int
    files: list[Path] = field(default_factory=list)

    def line(self) -> str:
        return (f"html report: {self.index} ({self.jobs} jobs, gallery {self.gallery}: {self.gifs} GIF(s), "
                f"{self.stills} still(s), {self.rendered} drawn now; {self.size_bytes / 1e6:.1f} MB)")


def _env():
    from jinja2 import Environment, FileSystemLoader, StrictUndefined, select_autoescape

    return Environment(loader=FileSystemLoader(TEMPLATES), autoescape=select_autoescape(["html"]),
                       undefined=StrictUndefined, trim_blocks=True, lstrip_blocks=True)


def _num(x, digits: int = 2, unit: str = "") -> str:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        return "-" if x is None or isinstance(x, (int, float)) else str(x)
    return f"{x:.{digits}f}{unit}"


def _realism(run: dict) -> str:
    real, floor = (run.get("realism") or {}).get("mean"), (run.get("realism_floor") or {}).get("mean")
    return "-" if real is None else f"{_num(real)} (floor {_num(floor)})"


def _result(job: Job, mode: str) -> dict:
    path = job.mode_dir(mode)
    return load_json(path / "result.json", "run result", "re-run the job") if path else {}


def _job_row(job: Job) -> dict:
    """A line of a job list: the Adv figures that matter in a gallery (No-Adv's score beside)."""
    r = job.record
    adv, no_adv = r.get("adv") or {}, r.get("no_adv") or {}
    return {"job": job, "no_adv_score": _num(no_adv.get("score")), "adv_score": _num(adv.get("score")),
            "ego_fault": "yes" if adv.get("ego_at_fault") else ("no" if adv else "-"),
            "adv_fault": "yes" if adv.get("adversary_at_fault") else ("no" if adv else "-"),
            "realism": _realism(adv) if adv else "-"}


def _figures(result: dict, run: dict) -> list[tuple[str, str]]:
    """(name, value) of one run: its record's Table 2 figures, then the nuPlan score's parts."""
    m = result.get("metrics") or {}
    out = [("score", _num(run.get("score"))), ("TTC in bound", str(run.get("ttc_in_bound", "-"))),
           ("ego at fault", str(run.get("ego_at_fault", "-"))), ("comfortable", str(run.get("comfortable", "-")))]
    if "controlled_s" in run:
        out += [("adversary at fault", str(run.get("adversary_at_fault"))), ("realism", _realism(run)),
                ("realism with speed", _num((run.get("realism") or {}).get("mean_with_speed"))),
                ("realism (network)", _num((run.get("realism_network") or {}).get("mean"))),
                ("controlled s", _num(run.get("controlled_s"), 1))]
    out += [(f"x {k}", _num(v)) for k, v in (m.get("multipliers") or {}).items()]
    out += [(f"+ {k}", _num(v, 3)) for k, v in (m.get("weighted") or {}).items()]
    out += [("min TTC", _num(m.get("min_ttc"), 2, " s")), ("ego progress", _num(m.get("ego_progress_m"), 1, " m")),
            ("expert progress", _num(m.get("expert_progress_m"), 1, " m")),
            ("end", str(result.get("end_reason", "-"))), ("simulated", _num(result.get("duration_s"), 1, " s"))]
    return out


def _events(result: dict) -> list[dict]:
    return [{"t": _num(e.get("t"), 1), "kind": e.get("kind", "?"),
             "details": ", ".join(f"{k} {_num(v) if isinstance(v, float) else v}" for k, v in e.items()
                                  if k not in ("t", "kind"))} for e in result.get("events") or []]


def _collisions(result: dict) -> list[dict]:
    return [{**c, "t": _num(c.get("t"), 1)} for c in (result.get("metrics") or {}).get("collisions") or []]


def _plots(jobs: list[Job], out: Path) -> list[dict]:
    """The text report's PNG plots, and per planner the score and ego at-fault by kind, No-Adv vs Adv
    (`scenarios.render.plots.stress_bars`, per-run values)."""
    from ..render import plots

    found = [{"src": p.name, "title": p.stem.replace("_", " ")} for p in sorted(out.glob("score_by_*.png"))]
    folder = out / "plots"
    for planner in dict.fromkeys(j.record["planner"] for j in jobs):
        ran = [j.record for j in jobs if j.record["planner"] == planner and "adv" in j.record]
        if not ran:
            continue
        results = {kind: {MODE_LABELS[m]: {"score": [r[m]["score"] for r in ran if r["kind"] == kind],
                                            "ego at-fault": [float(r[m]["ego_at_fault"]) for r in ran
                                                             if r["kind"] == kind]}
                          for m in ("no_adv", "adv")} for kind in dict.fromkeys(r["kind"] for r in ran)}
        path = folder / f"stress_{slug(planner)}.png"
        fig = plots.stress_bars(results, ["score", "ego at-fault"], out=path, title=f"{planner}: No-Adv vs Adv by kind")
        fig.clear()
        found.append({"src": f"plots/{path.name}", "title": f"{planner}: score and ego at-fault by kind"})
    return found


def _media(gallery: list[Fault], out: Path, max_gifs: int, workers: int, progress: bool) -> tuple[int, int, int]:
    """Render the gallery (the first `max_gifs` as GIFs, the rest as stills), fill each entry's media;
    (gifs, stills, drawn now)."""
    folder = out / "media"
    folder.mkdir(parents=True, exist_ok=True)
    tasks: dict[str, MediaTask] = {}
    gifs = stills = 0
    for i, f in enumerate(gallery):
        run = f.job.mode_dir("adv")
        if run is None:
            continue
        ext = "gif" if i < max_gifs else "png"
        name = media_name(run, f"{f.job.key}-adv", ext, f.t)
        tasks.setdefault(name, MediaTask(str(run), str(folder / name), f.t))
        f.media = {"src": f"media/{name}", "kind": ext}
        gifs, stills = gifs + (ext == "gif"), stills + (ext == "png")
    drawn = render_all(list(tasks.values()), workers=workers, progress=progress)
    for stale in folder.iterdir():  # renders of runs that changed, or of settings no longer used
        if stale.name not in tasks:
            stale.unlink()
    return gifs, stills, len(drawn)


def _write(env, name: str, path: Path, **context) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, env.get_template(name).render(**context))
    return path


def build_html_report(results: str | Path, out: str | Path | None = None, max_gifs: int = DEFAULT_MAX_GIFS,
                      workers: int = 2, progress: bool = True):
    """The text report (`build_report`) and the site beside it in `out` (default <batch dir>/report);
    returns (the text Report, the HtmlReport)."""
    from ..batch.report import build_report
    from ..batch.store import ResultStore, store_path
    from ..stress.table import varied_factors

    store_file = store_path(results)
    text = build_report(store_file, out)
    out = text.out
    with ResultStore(store_file, create=False) as store:
        jobs = load_jobs(store.rows(), store)
    adv_results = {j.key: _result(j, "adv") for j in jobs if "adv" in j.record}
    gallery = faults(jobs, adv_results)
    for f in gallery:
        f.ttc = _num((adv_results.get(f.job.key, {}).get("metrics") or {}).get("min_ttc"), 2, " s")
        f.realism = _realism(f.job.record["adv"])
    gifs, stills, drawn = _media(gallery, out, max(0, max_gifs), workers, progress)
    env = _env()
    title = f"stress: {len(jobs)} job(s), Table 2 layout"  # the text report's title (scenarios.batch.report)
    secs = sections(jobs, title) if jobs else []
    base = {"store": str(store_file), "columns": visible_columns(secs)}
    varied = varied_factors([j.record for j in jobs]) if jobs else []
    counts = {"jobs": len(jobs), "done": sum(j.status == "done" for j in jobs),
              "skipped": sum(j.status == "skipped" for j in jobs), "failed": sum(j.status == "failed" for j in jobs),
              "gifs": gifs, "stills": stills}
    assets = out / "assets"
    assets.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(TEMPLATES / "style.css", assets / "style.css")
    files = [assets / "style.css"]
    files.append(_write(env, "index.html", out / "index.html", root="", title=title, sections=secs, counts=counts,
                        plots=_plots(jobs, out) if jobs else [], gallery=gallery, varied=varied,
                        gallery_groups=[("the ego at fault", [f for f in gallery if f.who == "ego"]),
                                        ("the adversary at fault", [f for f in gallery if f.who != "ego"])],
                        job_rows=[_job_row(j) for j in jobs], texts=[f for f in TEXT_FILES if (out / f).is_file()],
                        **base))
    for sec in secs:
        for row in sec.rows:
            files.append(_write(env, "cell.html", out / row.link, root="../", title=f"{sec.title}: {row.planner} "
                                f"{row.label}", section=sec, row=row, varied=varied,
                                job_rows=[_job_row(j) for j in row.jobs], **base))
    media_of = {f.job.key: f.media for f in gallery if f.media}
    for job in jobs:
        modes = []
        for mode in ("no_adv", "adv"):
            if mode not in job.record:
                continue
            result = adv_results.get(job.key) if mode == "adv" else _result(job, mode)
            result = result or {}
            modes.append({"mode": mode, "label": MODE_LABELS[mode], "dir": str(job.mode_dir(mode) or "-"),
                          "media": media_of.get(job.key) if mode == "adv" else None,
                          "figures": _figures(result, job.record[mode]), "events": _events(result),
                          "collisions": _collisions(result),
                          "histograms": realism_panels(job.record[mode]) if mode == "adv" else []})
        factors = sorted((k, json.dumps(v) if isinstance(v, (dict, list)) else str(v))
                         for k, v in job.record.get("factors", {}).items())
        files.append(_write(env, "job.html", out / job.page, root="../", title=f"{job.record['scenario']} seed "
                            f"{job.record.get('seed')} {job.record['planner']}", job=job, r=_Rec(job.record),
                            modes=modes, factors=factors, **base))
    _prune(out / "jobs", {p.name for p in files if p.parent == out / "jobs"})
    _prune(out / "cells", {p.name for p in files if p.parent == out / "cells"})
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    html = HtmlReport(out, out / "index.html", len(jobs), len(gallery), gifs, stills, drawn, size, files)
    return text, html


class _Rec(dict):
    """A record whose missing keys read as None in templates (failed and skipped jobs have fewer)."""

    def __getattr__(self, name):
        value = self.get(name)
        return _Rec(value) if isinstance(value, dict) else value


def _prune(folder: Path, keep: set[str]) -> None:
    """Pages of jobs or cells a previous report had and this one does not."""
    if folder.is_dir():
        for p in folder.glob("*.html"):
            if p.name not in keep:
                p.unlink()
