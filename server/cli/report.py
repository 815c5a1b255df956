"""``pihr report``: the paper's kind of results from session logs and simulator JSON."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="the paper's kind of results tables and box plots from logs and JSON",
                       description="Group runs (pihr simulate / pihr demo JSON, session logs) by condition, pair "
                                   "them by subject (seed or session), and write per metric mean ± sd, the "
                                   "reduction against each other condition, paired t-tests, Cohen's d, a "
                                   "repeated-measures ANOVA with sphericity check and Greenhouse-Geisser "
                                   "correction, and box plots: Markdown, CSV and PNG.")
    p.add_argument("inputs", nargs="+", type=Path, help="JSON files from pihr simulate --json, or session logs (.db)")
    p.add_argument("--out", type=Path, required=True, help="folder for report.md, the CSV tables and boxplots.png")
    p.add_argument("--title", default="Study report")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pihr.server.extras import require
    require("study", "report")
    from pihr.server.study.export import ExportError
    from pihr.server.study.report import ReportError, report
    try:
        report(args.inputs, args.out, args.title)
    except (ReportError, ExportError, OSError) as e:  # a bad input is a one-line error, never a traceback
        print(f"pihr report: {e}", file=sys.stderr)
        return 2
    print((args.out / "report.md").read_text())
    print(f"wrote {args.out}/report.md, summary.csv, pairs.csv, anova.csv, boxplots.png")
    return 0

