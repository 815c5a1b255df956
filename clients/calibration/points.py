"""The files of calibration points: known table points, and the recorded pairs fitted to.

* table points (``--table-points``): a CSV of ``x, y, z`` (metres) per row, where the tracker
  is to be held;
* recorded pairs (``--points``): a CSV of ``tracking x, y, z, table x, y, z`` per row, as
  :func:`write_points` writes them after recording, or a TOML file of ``[[points]]`` tables
  for pairs typed in by hand.

Both CSVs allow a header row and ``#`` comment lines. Problems are ``FILE: line N: PROBLEM``.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Sequence

import numpy as np

from pihr.clients.calibration.checks import (
    CalibrationError,
    Problems,
    check_numbers,
    raise_problems,
    read_text,
    read_toml,
)

Point = tuple[float, float, float]
Pair = tuple[Point, Point]
"""``(tracking position, table point)``, metres."""
POINTS_HELP = "tracking x, y, z, table x, y, z"


def _is_numeric(cell: str) -> bool:
    try:
        float(cell)
        return True
    except ValueError:
        return False


def _number(cell: str, where: str) -> float:
    try:
        v = float(cell)
    except ValueError:
        raise CalibrationError(f"{where}: {cell.strip()!r} is not a number") from None
    if not math.isfinite(v):
        raise CalibrationError(f"{where}: non-finite number {cell.strip()!r}")
    return v


def _load_points_csv(path: Path, text: str) -> list[Pair]:
    out = []
    first = True
    for lineno, row in enumerate(csv.reader(text.splitlines()), start=1):
        cells = [c.strip() for c in row]
        if not any(cells) or cells[0].startswith("#"):
            continue
        where = f"{path}: line {lineno}"
        if first:
            first = False
            if not any(_is_numeric(c) for c in cells):
                continue  # a header row
        if len(cells) != 6:
            raise CalibrationError(f"{where}: expected 6 numbers ({POINTS_HELP}), got {len(cells)}")
        v = [_number(c, where) for c in cells]
        out.append(((v[0], v[1], v[2]), (v[3], v[4], v[5])))
    return out


def _load_points_toml(path: Path) -> list[Pair]:
    data = read_toml(path)
    errs: Problems = []
    for k in data:
        if k != "points":
            errs.append((k, "unknown key (expected [[points]] tables with tracking and table)"))
    raw = data.get("points")
    if not isinstance(raw, list):
        errs.append(("points", "missing: give [[points]] tables, each with tracking = [x, y, z] "
                               "and table = [x, y, z]"))
        raw = []
    out = []
    for i, p in enumerate(raw):
        k = f"points[{i}]"
        if not isinstance(p, dict):
            errs.append((k, "must be a table with tracking and table"))
            continue
        for extra in p:
            if extra not in ("tracking", "table", "name"):
                errs.append((f"{k}.{extra}", "unknown key (expected tracking, table, name)"))
        vals = []
        for key in ("tracking", "table"):
            if key not in p:
                errs.append((f"{k}.{key}", "missing (3 numbers, metres)"))
            else:
                vals.append(check_numbers(p[key], (3,), f"{k}.{key}", errs))
        if len(vals) == 2 and vals[0] is not None and vals[1] is not None:
            out.append((tuple(vals[0].tolist()), tuple(vals[1].tolist())))
    raise_problems(path, errs)
    return out


def load_points(path: str | Path) -> list[Pair]:
    """Recorded pairs from a CSV (6 numbers a row: tracking x, y, z, table x, y, z; an optional
    header row; ``#`` comments) or a TOML file (``.toml``: ``[[points]] tracking = [...]
    table = [...]``). At least 3 pairs; raise CalibrationError otherwise."""
    path = Path(path)
    if path.suffix.lower() == ".toml":
        pts = _load_points_toml(path)
    else:
        pts = _load_points_csv(path, read_text(path))
    if len(pts) < 3:
        raise CalibrationError(f"{path}: {len(pts)} point{'s' if len(pts) != 1 else ''}, need at least 3 "
                               f"rows ({POINTS_HELP}) not on one line")
    return pts


def load_table_points(path: str | Path) -> list[Point]:
    """A CSV of table points, x, y, z in metres per row (a header row and # comments allowed).
    At least 3; raise CalibrationError otherwise."""
    path = Path(path)
    rows: list[Point] = []
    for n, row in enumerate(csv.reader(read_text(path).splitlines()), start=1):
        if not row or row[0].strip().startswith("#"):
            continue
        try:
            values = [float(c) for c in row]
        except ValueError:
            if not rows and n == 1:
                continue  # a header
            raise CalibrationError(f"{path}: line {n}: not three numbers: {','.join(row)}") from None
        if len(values) != 3 or not all(np.isfinite(values)):
            raise CalibrationError(f"{path}: line {n}: want x, y, z (finite, metres), got {','.join(row)}")
        rows.append((values[0], values[1], values[2]))
    if len(rows) < 3:
        raise CalibrationError(f"{path}: {len(rows)} table points; calibration needs at least 3, not all on a line")
    return rows


def write_points(path: str | Path, recorded: Sequence[tuple[Sequence[float], Sequence[float], float]]) -> None:
    """Write recorded ``(tracking position, table point, spread)`` triples as the CSV that
    :func:`load_points` reads (the spread is reported when recording, not kept)."""
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["tracking_x", "tracking_y", "tracking_z", "table_x", "table_y", "table_z"])
        for trk, tab, _ in recorded:
            w.writerow([f"{v:.6f}" for v in (*trk, *tab)])
