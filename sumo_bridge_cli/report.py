"""`sumo-bridge report RESULTS`: tables, CSV/Parquet and plots recomputed from a results store."""
from __future__ import annotations

from networks.bounds import WORKERS, Bound
from networks.errors import UserError

from .args import number, writable_dir

MAX_GIFS = Bound(0, 100_000, integer=True)


def add_html_flags(p, workers: bool = True) -> None:
    """--html and --max-gifs (and --workers, for report): shared with `stress --html`."""
    from scenarios.report_html import DEFAULT_MAX_GIFS

    p.add_argument("--html", action="store_true",
                   help="also write a static site in the report directory (index.html: Table 2 with links to the "
                        "runs behind each cell, plots, a gallery of rendered faults, a page per job); opens from "
                        "the file system, no server")
    p.add_argument("--max-gifs", type=number(MAX_GIFS), default=None, metavar="N",
                   help=f"with --html: render at most N gallery runs as GIFs, the rest as stills (default "
                        f"{DEFAULT_MAX_GIFS}); renders are cached by run")
    if workers:
        p.add_argument("--workers", type=number(WORKERS), default=2, help="with --html: parallel renders (default 2)")


def html_options(args) -> dict:
    """The build_html_report keywords of the flags; --max-gifs without --html is a user error."""
    from scenarios.report_html import DEFAULT_MAX_GIFS

    if args.max_gifs is not None and not args.html:
        raise UserError("--max-gifs goes with --html")
    return {"max_gifs": DEFAULT_MAX_GIFS if args.max_gifs is None else args.max_gifs,
            "workers": getattr(args, "workers", 2), "progress": not args.quiet}


def add_parser(sub) -> None:
    p = sub.add_parser("report", help="tables, CSV/Parquet exports and plots of a batch's results store",
                       description="Per-factor tables of each metric (mean and 95 %% confidence interval over "
                                   "seeds), runs.csv / runs.parquet, summary.parquet and PNG plots (score by "
                                   "traffic model, by network parameter). With --rescore the stored run logs are "
                                   "scored again first, so numbers of older metric code are never mixed in.")
    p.add_argument("results", help="batch directory or its results.sqlite")
    p.add_argument("-o", "--out", default=None, help="report directory (default RESULTS/report)")
    p.add_argument("--rescore", action="store_true",
                   help="first score every stored run log again with the current metric code (result.json, "
                        "stress records and the store's rows are updated; no simulation runs again)")
    p.add_argument("--force", action="store_true", help="with --rescore: also jobs already at this metric version")
    p.add_argument("--quiet", action="store_true", help="print only where the report went")
    add_html_flags(p)
    p.set_defaults(func=execute)


def execute(args) -> int:
    from scenarios.batch.report import build_report

    if args.out is not None:
        writable_dir(args.out)
    if args.force and not args.rescore:
        raise UserError("--force goes with --rescore")
    if args.workers != 2 and not args.html:
        raise UserError("--workers goes with --html")
    html = html_options(args)
    if args.rescore:
        from scenarios.batch.rescore import rescore

        print(rescore(args.results, force=args.force, progress=not args.quiet).line())
    if args.html:
        from scenarios.report_html import build_html_report

        report, site = build_html_report(args.results, args.out, **html)
    else:
        report, site = build_report(args.results, args.out), None
    if not args.quiet:
        print(report.text)
    print(f"report: {report.out} ({len(report.files)} files)")
    if site is not None:
        print(site.line())
    return 0
