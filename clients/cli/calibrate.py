"""``pihr calibrate``: fit the tracking → table transform from recorded points.

The arguments and what is printed live here; reading, recording, fitting and writing are
:mod:`pihr.clients.calibration`'s. Exit status: 0 written, 1 residual above ``--max-residual``,
2 bad input (a ``pihr calibrate: FILE: KEY: PROBLEM`` line per problem).
"""

from __future__ import annotations

import argparse
import math
import sys
from datetime import datetime, timezone
from pathlib import Path
from typing import Sequence

import numpy as np

from pihr.clients.calibration.checks import CalibrationError
from pihr.clients.calibration.fit import calibrate
from pihr.clients.calibration.points import POINTS_HELP, Pair, load_points, load_table_points, write_points
from pihr.clients.calibration.record import record
from pihr.clients.calibration.roles import TRANSFORM_KEY, load_roles
from pihr.clients.calibration.writer import update_transform
from pihr.clients.trackers.base import TrackerError
from pihr.clients.trackers.openvr_backend import OpenVRBackend
from pihr.clients.trackers.transform import Rigid

DEFAULT_MAX_RESIDUAL_MM = 5.0
"""``pihr calibrate`` exits 1 (and writes nothing, unless ``--force``) above this RMS residual."""
DESCRIPTION = ("Fit the transform from the tracking space to the table frame (least squares) from three or more "
               "tracker positions recorded at known table points, report the residual, and write it into the roles "
               "file's [table_from_tracking].")


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="fit the tracking → table transform from recorded points",
                       description=DESCRIPTION)
    add_arguments(p)
    p.set_defaults(func=run)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``pihr calibrate``."""
    parser.add_argument("--roles", type=Path, required=True,
                        help="roles file (TOML), updated in place with the fitted transform")
    parser.add_argument("--points", type=Path, required=True,
                        help=f"recorded pairs, CSV ({POINTS_HELP} per row, metres) or TOML "
                             "([[points]] tracking = [...] table = [...]); at least 3")
    parser.add_argument("--max-residual", type=float, default=DEFAULT_MAX_RESIDUAL_MM, metavar="MM",
                        help="RMS residual (mm) above which to warn, exit 1 and write nothing "
                             "(default: %(default)g)")  # written out: main()'s parser has argparse's plain help
    parser.add_argument("--scale", action="store_true", help="also fit a uniform scale (without: rigid)")
    parser.add_argument("--force", action="store_true", help="write the transform even above --max-residual")
    parser.add_argument("--dry-run", action="store_true", help="fit and print, write nothing")
    rec = parser.add_argument_group("recording the points first (OpenVR)")
    rec.add_argument("--record", metavar="SERIAL", default=None,
                     help="first record --points: hold this tracker on each of --table-points in turn")
    rec.add_argument("--table-points", type=Path, default=None, metavar="CSV",
                     help="with --record: the known table points, x, y, z (m) per row")
    rec.add_argument("--samples", type=int, default=90, help="with --record: poses averaged per point")


def _fmt(v) -> str:
    return "[" + ", ".join(f"{round(float(x), 6) + 0.0:+.6f}" for x in v) + "]"


def _err(msg: str) -> int:
    for line in str(msg).splitlines() or [""]:
        print(f"pihr calibrate: {line}", file=sys.stderr)
    return 2


def _print_fit(args: argparse.Namespace, pts: list[Pair], fit: Rigid, rms: float, per_point: np.ndarray) -> int:
    """Print the transform and the residuals; the index of the worst point."""
    print(f"{TRANSFORM_KEY} fitted to {len(pts)} points ({'with scale' if args.scale else 'rigid'}):")
    for i, row in enumerate(fit.rotation):
        print(f"  {'rotation' if i == 0 else '':<11} {_fmt(row)}")
    print(f"  {'translation':<11} {_fmt(fit.translation)} m")
    if args.scale:
        print(f"  {'scale':<11} {fit.scale:.6f}")
    up = fit.rotation @ np.array([0.0, 1.0, 0.0])
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, float(up[2])))))
    print(f"  tracking up (+y) → table {_fmt(up)}, {tilt:.2f}° from the table's z")
    worst = int(np.argmax(per_point))
    print(f"RMS residual {rms * 1e3:.2f} mm (limit {args.max_residual:g} mm); per point:")
    for i, ((trk, tab), r) in enumerate(zip(pts, per_point), start=1):
        mark = "  <- largest" if i - 1 == worst and len(pts) > 1 else ""
        print(f"  {i:>3}: {r * 1e3:8.2f} mm   tracking {_fmt(trk)} → table {_fmt(tab)}{mark}")
    return worst


def run(args: argparse.Namespace) -> int:
    """``pihr calibrate``: 0 written, 1 residual above ``--max-residual``, 2 bad input."""
    if not (math.isfinite(args.max_residual) and args.max_residual > 0):
        return _err(f"--max-residual: must be a positive number of mm, got {args.max_residual:g}")
    if getattr(args, "record", None):
        code = _record(args)
        if code:
            return code
    try:
        load_roles(args.roles, require_transform=False)  # a broken roles file is reported first
        pts = load_points(args.points)
        try:
            fit, rms, per_point = calibrate(pts, scale=args.scale)
        except ValueError as e:
            raise CalibrationError(f"{args.points}: {e}") from None
    except CalibrationError as e:
        return _err(str(e))

    worst = _print_fit(args, pts, fit, rms, per_point)
    rms_mm = rms * 1e3
    too_large = rms_mm > args.max_residual
    if too_large:
        print(f"warning: RMS residual {rms_mm:.2f} mm exceeds --max-residual {args.max_residual:g} mm "
              f"(point {worst + 1} is off by {per_point[worst] * 1e3:.2f} mm: re-record it, or check the "
              f"table coordinates)", file=sys.stderr)
    if args.dry_run:
        print("dry run: nothing written")
    elif too_large and not args.force:
        print(f"{args.roles} not written (--force writes it anyway)")
    else:
        stamp = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        comments = [f"fitted by `pihr calibrate` from {args.points.name} on {stamp}: {len(pts)} points, "
                    f"RMS residual {rms_mm:.2f} mm"]
        try:
            update_transform(args.roles, fit, comments)
        except CalibrationError as e:
            return _err(str(e))
        except OSError as e:
            return _err(f"{args.roles}: cannot write: {e.strerror or e}")
        print(f"wrote {args.roles}")
    return 1 if too_large else 0


def _record(args: argparse.Namespace) -> int:
    """``--record``: ask for each table point in turn, average the tracker there, write --points."""
    if args.table_points is None:
        return _err("--record needs --table-points CSV (the known table points, x, y, z per row)")
    try:
        points = load_table_points(args.table_points)
        backend = OpenVRBackend()
    except (CalibrationError, TrackerError) as e:
        return _err(str(e))

    def ready(i: int, p: Sequence[float]) -> None:
        input(f"point {i + 1}/{len(points)}: put tracker {args.record} on table point "
              f"({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m and press Enter ")

    try:
        got = record(backend, args.record, points, args.samples, ready)
    except TrackerError as e:
        return _err(str(e))
    finally:
        backend.close()
    for i, (_, _, spread) in enumerate(got, start=1):
        print(f"  point {i}: spread {spread * 1e3:.2f} mm over {args.samples} poses")
    try:
        write_points(args.points, got)
    except OSError as e:
        return _err(f"{args.points}: cannot write: {e.strerror or e}")
    print(f"wrote {args.points}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``pihr calibrate`` on its own (the tests, ``python -m pihr.clients.cli.calibrate``)."""
    parser = argparse.ArgumentParser(prog="pihr calibrate", description=DESCRIPTION)
    add_arguments(parser)
    try:
        args = parser.parse_args(sys.argv[1:] if argv is None else list(argv))
    except SystemExit as e:  # argparse has printed its usage line and error
        return int(e.code) if isinstance(e.code, int) else 2
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
