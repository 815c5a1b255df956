"""``pihr export``: a session log as CSV files."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="a session log as CSV files (events, interactions, poses, users, meta)",
                       description="Write a session log's records as CSV files a pandas or R user reads "
                                   "directly; the columns are in docs/study.md. The log is opened read-only; "
                                   "a file that is not a pihr log (its schema, its cells) is refused.")
    p.add_argument("db", type=Path, help="the session log (pihr serve --db)")
    p.add_argument("--out", type=Path, required=True, help="folder for the CSV files")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pihr.server.study.export import ExportError, export
    try:
        counts = export(args.db, args.out)
    except (ExportError, OSError) as e:  # a bad log is a one-line error, never a traceback
        print(f"pihr export: {e}", file=sys.stderr)
        return 2
    for name, n in counts.items():
        print(f"{args.out / name}: {n} rows")
    return 0

