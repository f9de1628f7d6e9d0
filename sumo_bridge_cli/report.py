"""`sumo-bridge report RESULTS`: tables, CSV/Parquet and plots recomputed from a results store."""
from __future__ import annotations

from networks.errors import UserError

from .args import writable_dir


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
    p.set_defaults(func=execute)


def execute(args) -> int:
    from scenarios.batch.report import build_report

    if args.out is not None:
        writable_dir(args.out)
    if args.force and not args.rescore:
        raise UserError("--force goes with --rescore")
    if args.rescore:
        from scenarios.batch.rescore import rescore

        print(rescore(args.results, force=args.force, progress=not args.quiet).line())
    report = build_report(args.results, args.out)
    if not args.quiet:
        print(report.text)
    print(f"report: {report.out} ({len(report.files)} files)")
    return 0
