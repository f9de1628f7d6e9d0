"""The HTML stress report of a small real batch (2 kinds x 2 planners, libsumo, the diffusion adversary):
the same numbers as the text report, links that resolve inside the report, a gallery of every fault with
its GIF, renders cached by run, and a page a real headless browser draws."""
from __future__ import annotations

import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

import numpy as np
import pytest
from PIL import Image

from scenarios.batch import BatchOptions, load_grid, run_batch
from scenarios.report_html import build_html_report
from scenarios.stress.table import load_records
from sumo_bridge_cli.main import main
from .cli_helpers import one_line_error

pytestmark = pytest.mark.slow  # SUMO scenes and diffusion sampling: -m 'not slow' skips them

# Two library scenes, shortened (and replanning every 0.4 s) to keep the batch near 30 s on 2 cores.
# keep-lane drives on at constant speed, so the braking leader is hit (~6.8 s): the gallery has an entry.
SCENES = {"lead-brake-straight": ("lead-brake-short", 7.0), "cut-in-straight": ("cut-in-short", 3.0)}
GRID = """
name = "html"
[grid]
scenarios = ["scenes/*.toml"]
planners = ["idm", "keep-lane"]
seeds = 1
"""
TEXT_ROW = re.compile(r"^(?P<planner>\S+)\s+(?P<mode>No-Adv|Adv)\s+(?P<score>\S+)\s+(?:\+-\s*(?P<ci>\S+)\s+)?"
                      r"(?P<ttc>\S+) %\s+(?P<ego_at_fault>\S+) %\s+(?P<comfort>\S+) %\s+(?P<realism>-|\S+ \(\S+\))\s+"
                      r"(?P<network>-|\S+ \(\S+\))\s+(?P<pooled>\S+)\s+(?P<ctrl>\S+)\s+(?P<adv_at_fault>-|\S+ %)$")
NOTE = re.compile(r"^\s+(scenes \d+, skipped \(no candidate\) \d+(, failed \d+)?)$")


class Page(HTMLParser):
    """What the tests read from a page: links, Table 2 cells (data-col spans), notes, cards and ids."""

    def __init__(self, path: Path):
        super().__init__()
        self.links, self.ids, self.cards, self.tables = [], set(), [], {}
        self._table = self._row = self._col = self._note = None
        self.feed(path.read_text())

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.links += [a[k] for k in ("href", "src") if a.get(k)]
        if a.get("id"):
            self.ids.add(a["id"])
        if tag == "table" and "data-title" in a:
            self._table = self.tables.setdefault(a["data-title"], {"rows": {}, "notes": {}})
        elif tag == "tr" and self._table is not None and "data-mode" in a:
            self._row = self._table["rows"].setdefault((a["data-planner"], a["data-mode"]), {"links": []})
        elif tag == "span" and self._row is not None and "data-col" in a:
            self._col = a["data-col"]
            self._row[self._col] = ""
        elif tag == "td" and self._table is not None and "data-note" in a:
            self._note = a["data-note"]
            self._table["notes"][self._note] = ""
        elif tag == "a" and self._row is not None:
            self._row["links"].append(a["href"])
        elif tag == "article" and "data-job" in a:
            self.cards.append({"job": a["data-job"], "who": a["data-who"], "img": None})
        elif tag == "img" and self.cards and self.cards[-1]["img"] is None and "card" not in a.get("class", ""):
            self.cards[-1]["img"] = a["src"]

    def handle_endtag(self, tag):
        if tag == "span":
            self._col = None
        elif tag == "td":
            self._note = None
        elif tag == "tr":
            self._row = None
        elif tag == "table":
            self._table = None

    def handle_data(self, data):
        if self._col is not None:
            self._row[self._col] += data
        if self._note is not None:
            self._table["notes"][self._note] += data


def text_tables(text: str) -> dict:
    """The text report's Table 2 sections: {title: {"rows": {(planner, mode): cells}, "notes": {planner: line}}}."""
    out, lines = {}, text.splitlines()
    for i, line in enumerate(lines):
        if line.startswith("planner ") and i > 0:
            table = out.setdefault(lines[i - 1], {"rows": {}, "notes": {}})
            planner = None
            for row in lines[i + 2:]:
                m, n = TEXT_ROW.match(row), NOTE.match(row)
                if m:
                    cells = {k: (v or "").strip() for k, v in m.groupdict().items()}
                    planner = cells.pop("planner")
                    table["rows"][(planner, cells.pop("mode"))] = cells
                elif n:
                    table["notes"][planner] = n.group(1)
                else:
                    break
    return out


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    from scenarios.stress.spec import library_dir

    tmp = tmp_path_factory.mktemp("html")
    (tmp / "scenes").mkdir()
    for src, (name, duration) in SCENES.items():
        text = (library_dir() / f"{src}.toml").read_text()
        for key, value in (("name", f'"{name}"'), ("duration", duration), ("replan_every", 4)):
            text, n = re.subn(rf"^{key} = .*$", f"{key} = {value}", text, count=1, flags=re.M)
            assert n == 1, (src, key)
        (tmp / "scenes" / f"{name}.toml").write_text(text)
    (tmp / "grid.toml").write_text(GRID)
    summary = run_batch(load_grid(tmp / "grid.toml"), BatchOptions(out=tmp / "pool", workers=2, quiet=True))
    assert summary.done == 4 and summary.failed == 0
    return tmp / "pool"


@pytest.fixture(scope="module")
def site(batch):
    assert main(["report", str(batch), "--html", "--quiet"]) == 0
    return batch / "report"


def test_html_holds_the_text_reports_numbers(site):
    text = text_tables((site / "stress_table.txt").read_text())
    html = Page(site / "index.html").tables
    assert len(text) == 3 and set(html) == set(text)  # overall and the two kinds, under the same titles
    for title, table in text.items():
        assert {p for p, _ in table["rows"]} == {"idm", "keep-lane"}
        assert set(html[title]["rows"]) == set(table["rows"]), title
        for key, cells in table["rows"].items():
            shown = {k: v.strip() for k, v in html[title]["rows"][key].items() if k != "links"}
            shown.setdefault("ci", "")
            assert shown == cells, (title, key)
        assert {p: " ".join(v.split()) for p, v in html[title]["notes"].items()} == table["notes"], title


def test_every_link_resolves_to_a_file_in_the_report(site):
    pages = sorted(site.rglob("*.html"))
    assert len(pages) >= 1 + 4 + 3 * 4  # the index, a page per job, a page per Table 2 row
    root = site.resolve()
    for page in pages:
        for link in Page(page).links:
            parts = urlsplit(link)
            assert not parts.scheme and not parts.netloc, (page, link)  # no server, no CDN
            target = (page.parent / unquote(parts.path)).resolve() if parts.path else page.resolve()
            assert target.is_file() and root in target.parents, (page, link)
            if parts.fragment and target.suffix == ".html":
                assert parts.fragment in Page(target).ids, (page, link)


def test_gallery_is_every_fault_with_its_gif_and_cells_link_the_runs_behind_them(batch, site):
    records = {r["hash"][:16]: r for r in _records_with_hash(batch)}
    faults = {(h, "ego") for h, r in records.items() if r["adv"]["ego_at_fault"]}
    faults |= {(h, "adversary") for h, r in records.items() if r["adv"].get("adversary_at_fault")}
    assert faults, "keep-lane should rear-end the braking leader of lead-brake-straight"
    index = Page(site / "index.html")
    assert {(c["job"], c["who"]) for c in index.cards} == faults
    for card in index.cards:
        with Image.open(site / card["img"]) as gif:
            assert gif.format == "GIF" and gif.n_frames > 10 and gif.size == (800, 450)
        job = (site / "jobs" / f"{card['job']}.html").read_text()
        assert card["img"] in job.replace("../", "") and "collision" in job and "adversary_takeover" in job
    for title, table in index.tables.items():
        for (planner, mode), row in table["rows"].items():
            cell = site / row["links"][0]
            jobs = {Path(link).stem for link in Page(cell).links if "/jobs/" in f"/{link}"}
            behind = {h for h, r in records.items() if r["planner"] == planner
                      and (title.startswith("stress") or title == f"kind {r['kind']}")}
            assert jobs == behind, (title, planner, mode)


def test_renders_are_cached_by_run_and_max_gifs_bounds_them(batch, site):
    before = {p.name: p.stat().st_mtime_ns for p in (site / "media").iterdir()}
    _, again = build_html_report(batch, progress=False)
    assert again.rendered == 0 and again.gifs == len(before)
    assert {p.name: p.stat().st_mtime_ns for p in (site / "media").iterdir()} == before
    _, still = build_html_report(batch, batch / "stills", max_gifs=0, progress=False)
    assert still.gifs == 0 and still.stills == again.gallery
    assert sorted(p.suffix for p in (batch / "stills" / "media").iterdir()) == [".png"] * still.stills
    assert again.size_bytes < 50e6


@pytest.mark.skipif(shutil.which("chromium") is None, reason="needs Debian's chromium (.ci/run installs it)")
def test_the_page_opens_in_a_headless_browser(site, tmp_path):
    shot = tmp_path / "shot.png"
    subprocess.run(["chromium", "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                    f"--user-data-dir={tmp_path / 'profile'}", "--window-size=1200,900", f"--screenshot={shot}",
                    (site / "index.html").resolve().as_uri()], check=True, capture_output=True, timeout=60)
    img = np.asarray(Image.open(shot).convert("RGB"))
    colours, counts = np.unique(img.reshape(-1, 3), axis=0, return_counts=True)
    assert img.shape[:2] == (900, 1200)
    assert len(colours) > 50 and counts.max() < 0.9 * counts.sum()  # text, tables and the header, not blank




def test_bad_input_is_one_line_and_exit_2(batch, tmp_path, capsys):
    one_line_error(capsys, ["report", str(batch), "--max-gifs", "3"], "--max-gifs", "--html")
    one_line_error(capsys, ["report", str(batch), "--html", "--max-gifs", "-1"], "--max-gifs")
    one_line_error(capsys, ["report", str(tmp_path / "nope"), "--html"], "no results store")
    blocker = tmp_path / "file"
    blocker.write_text("")
    one_line_error(capsys, ["report", str(batch), "--html", "-o", str(blocker)], "-o", "cannot write")
    one_line_error(capsys, ["stress", "--max-gifs", "2", "-o", str(tmp_path / "s")], "--max-gifs", "--html")


def _records_with_hash(batch: Path) -> list[dict]:
    """The store's stress records, each with its job hash (load_records reads one row at a time)."""
    from scenarios.batch import ResultStore

    with ResultStore(batch, create=False) as store:
        rows = store.rows()
    out = []
    for row in rows:
        recs = load_records(batch, {row["config_hash"]})
        out += [{**r, "hash": row["config_hash"]} for r in recs]
    return out


def test_a_job_page_shows_the_adversarys_histograms_against_its_reference(batch, site):
    from scenarios.report_html.histograms import realism_panels

    shown = 0
    for h, r in {r["hash"][:16]: r for r in _records_with_hash(batch)}.items():
        page = (site / "jobs" / f"{h}.html").read_text()
        panels = realism_panels(r["adv"])
        assert len(panels) == (4 if r["adv"].get("realism_hist") else 0)
        for p in panels:  # each term drawn, with the run's own deviation for it
            assert f'data-term="{p["name"]}"' in page and f"deviation {r['adv']['realism'][p['name']]:.2f}" in page
            assert p["adversary"] in page and p["reference"] in page
        shown += bool(panels)
    assert shown, "every job of this batch has an adversary that was taken over"
