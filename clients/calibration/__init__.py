"""Tracker roles and the calibration from tracking space to the table frame.

One concern a module: :mod:`.roles` the roles file (tracker serials → roles, and the transform;
its schema and loading), :mod:`.writer` writing it, :mod:`.points` the files of calibration
points, :mod:`.record` recording them with a tracker, :mod:`.fit` the least-squares fit, and
:mod:`.checks` the error and the checks the files share. ``pihr calibrate`` is
:mod:`pihr.clients.cli.calibrate`. Like every client, this package never imports the server.

The names below are re-exported for callers of the former single module.
"""

from pihr.clients.calibration.checks import CalibrationError
from pihr.clients.calibration.fit import calibrate
from pihr.clients.calibration.points import load_points, load_table_points, write_points
from pihr.clients.calibration.roles import ROLES, TRANSFORM_KEY, Device, Roles, load_roles, parse_roles
from pihr.clients.calibration.writer import roles_to_toml, update_transform, write_roles

__all__ = [
    "CalibrationError",
    "Device",
    "Roles",
    "ROLES",
    "TRANSFORM_KEY",
    "calibrate",
    "load_points",
    "load_roles",
    "load_table_points",
    "parse_roles",
    "roles_to_toml",
    "update_transform",
    "write_points",
    "write_roles",
]
