"""`sumo-bridge report RESULTS`: tables, CSV/Parquet and plots recomputed from a results store."""
from __future__ import annotations

from .args import writable_dir


def add_parser(sub) -> None:
    p = sub.add_parser("report", help="tables, CSV/Parquet exports and plots of a batch's results store",
                       description="Per-factor tables of each metric (mean and 95 %% confidence interval over "
                                   "seeds), runs.csv / runs.parquet, summary.parquet and PNG plots (score by "
                                   "traffic model, by network parameter).")
    p.add_argument("results", help="batch directory or its results.sqlite")
    p.add_argument("-o", "--out", default=None, help="report directory (default RESULTS/report)")
    p.add_argument("--quiet", action="store_true", help="print only where the report went")
    p.set_defaults(func=execute)


def execute(args) -> int:
    from scenarios.batch.report import build_report

    if args.out is not None:
        writable_dir(args.out)
    report = build_report(args.results, args.out)
    if not args.quiet:
        print(report.text)
    print(f"report: {report.out} ({len(report.files)} files)")
    return 0
