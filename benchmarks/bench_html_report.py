"""Time `sumo-bridge report DIR --html` on a stress store: build time (GIFs included) and size, cold and
again with every render cached. Targets: a >= 60-job store in <= 3 minutes, under 50 MB.

Run: nice -n 10 python benchmarks/bench_html_report.py [--store DIR] [--jobs N] [--max-gifs 40] [--workers 2]
                                                       [--keep DIR]
The store is copied to a temporary folder first (its run directories without the fcd.xml files, which the
report does not read; with --jobs, only the first N stress jobs), so the original is never written.
"""
from __future__ import annotations

import argparse
import shutil
import sqlite3
import tempfile
import time
from pathlib import Path

SKIP = shutil.ignore_patterns("fcd.xml", "replay.fcd.xml")


def copy_store(src: Path, dst: Path, jobs: int | None) -> int:
    """results.sqlite and the run directories of its (first `jobs`) rows into dst; returns the row count."""
    dst.mkdir(parents=True)
    shutil.copy2(src / "results.sqlite", dst / "results.sqlite")
    with sqlite3.connect(dst / "results.sqlite") as db:
        if jobs is not None:
            db.execute("DELETE FROM runs WHERE rowid NOT IN (SELECT rowid FROM runs ORDER BY rowid LIMIT ?)", (jobs,))
        rows = db.execute("SELECT run_dir FROM runs").fetchall()
    for (run_dir,) in rows:
        if run_dir and (src / run_dir).is_dir():
            shutil.copytree(src / run_dir, dst / run_dir, ignore=SKIP)
    return len(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", default="/work/bench/lib/fast", help="a stress batch directory (default: %(default)s)")
    ap.add_argument("--jobs", type=int, default=None, help="only the first N jobs of the store (default: all)")
    ap.add_argument("--max-gifs", type=int, default=40)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--keep", default=None, metavar="DIR", help="copy into DIR (must not exist) and keep it")
    args = ap.parse_args()
    from scenarios.report_html import build_html_report

    with tempfile.TemporaryDirectory(prefix="bench-html-") as tmp:
        store = Path(args.keep) if args.keep else Path(tmp) / "store"
        n = copy_store(Path(args.store), store, args.jobs)
        t0 = time.perf_counter()
        _, cold = build_html_report(store, max_gifs=args.max_gifs, workers=args.workers, progress=False)
        cold_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        _, warm = build_html_report(store, max_gifs=args.max_gifs, workers=args.workers, progress=False)
        warm_s = time.perf_counter() - t0
        mb = cold.size_bytes / 1e6
        gif_mb = sum(p.stat().st_size for p in (cold.out / "media").glob("*.gif")) / 1e6
        print(f"store: {n} rows, {cold.jobs} stress jobs; gallery {cold.gallery} runs: {cold.gifs} GIF(s) "
              f"({gif_mb:.1f} MB), {cold.stills} still(s); {len(list(cold.out.rglob('*.html')))} pages")
        print(f"cold build: {cold_s:.1f} s ({cold.rendered} renders, {args.workers} workers), {mb:.1f} MB; "
              f"target <= 180 s: {'ok' if cold_s <= 180 else 'MISSED'}, < 50 MB: {'ok' if mb < 50 else 'MISSED'}")
        print(f"again, renders cached: {warm_s:.1f} s ({warm.rendered} renders)")


if __name__ == "__main__":
    main()
