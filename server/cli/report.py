"""``pihr report``: the paper's analysis of a study, from session logs, simulator JSON and questionnaires."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="the paper's analysis: statistics tables and box plots from logs, JSON and "
                                      "questionnaires",
                       description="Group runs (session logs: live; pihr simulate / pihr demo JSON: simulated; "
                                   "never pooled unless --pool) by condition, pair them by subject (a log's "
                                   "participant, a seed), and write per metric mean ± sd, box-plot outliers, "
                                   "Shapiro-Wilk, RM-ANOVA (Mauchly, Greenhouse-Geisser) or Friedman, paired "
                                   "t-tests or Wilcoxon signed-rank tests against the reference condition with "
                                   "Bonferroni adjustment, Cohen's d; per-user figures and the fairness gap of "
                                   "multi-user runs; the NASA-TLX and usability questionnaires (--questionnaire). "
                                   "Markdown, CSV, PNG and SVG. docs/study.md says what each table means.")
    p.add_argument("inputs", nargs="*", type=Path, help="session logs (.db) and JSON files of pihr simulate --json")
    p.add_argument("--out", type=Path, required=True,
                   help="folder for report.md, report.json, the CSV tables and the figures (.png, .svg)")
    p.add_argument("--title", default="Study report")
    p.add_argument("--against", metavar="COND", default=None,
                   help="the reference condition every other is compared with (default: the first condition given)")
    p.add_argument("--pool", action="store_true",
                   help="pool live sessions and simulated runs into one analysis (by default each gets its section)")
    p.add_argument("--drop-outliers", action="store_true",
                   help="remove the box plot's outliers (beyond 1.5 IQR) before the tests; by default they are "
                        "only reported")
    p.add_argument("--tests", default="auto", choices=["auto", "parametric", "nonparametric"],
                   help="auto: Shapiro-Wilk chooses per measure; or force one family (Likert items are "
                        "always non-parametric)")
    p.add_argument("--questionnaire", type=Path, metavar="FILE.csv", default=None,
                   help="NASA-TLX and usability answers, one row per participant and condition "
                        "(docs/questionnaire-template.csv)")
    p.add_argument("--complement", default="", metavar="COL,...",
                   help="questionnaire columns answered the other way round, read as 100 - x (TLX) or 8 - x "
                        "(1-7 items); e.g. performance when the form reads 0 = failure")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pihr.server.extras import require
    require("study", "report")
    from pihr.server.study.export import ExportError
    from pihr.server.study.report import ReportError, report
    complement = [c.strip().lower() for c in args.complement.split(",") if c.strip()]
    if complement and args.questionnaire is None:
        print("pihr report: --complement: only with --questionnaire", file=sys.stderr)
        return 2
    try:
        result = report(args.inputs, args.out, args.title, against=args.against, pool=args.pool,
                        drop_outliers=args.drop_outliers, tests=args.tests, questionnaire=args.questionnaire,
                        complement=complement)
    except (ReportError, ExportError, OSError) as e:  # a bad input is a one-line error, never a traceback
        print(f"pihr report: {e}", file=sys.stderr)
        return 2
    print((args.out / "report.md").read_text(encoding="utf-8"))
    print(f"wrote {args.out}/: {', '.join(result['written'])}")
    return 0
