"""``pihr calibrate``: fit the tracking → table transform from recorded points."""

from __future__ import annotations

import argparse

from pihr.clients import calibration


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="fit the tracking → table transform from recorded points",
                       description="Fit the transform from the tracking space to the table frame (least squares) "
                                   "from three or more tracker positions recorded at known table points, report "
                                   "the residual, and write it into the roles file.")
    calibration.add_arguments(p)
    p.set_defaults(func=calibration.run)
