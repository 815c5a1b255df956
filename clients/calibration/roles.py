"""The roles file: which tracker is whose hand or which prop, and where the table is.

A **roles file** (TOML) names each tracker by its serial number (the device id of
:mod:`pihr.clients.trackers`) and holds the transform from the tracking space (OpenVR:
right-handed, ``+y`` up, ``-z`` forward) to the table frame of the protocol (metres, origin at a
table corner, ``x`` right, ``y`` away from the user, ``z`` up)::

    [[devices]]
    serial = "LHR-1234ABCD"
    role = "hand"
    user = "u1"

    [[devices]]
    serial = "LHR-5678EF01"
    role = "prop"
    prop = "R1"

    [table_from_tracking]          # table = scale · rotation @ tracking + translation
    rotation = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]
    translation = [1.0, -0.3, -0.75]
    scale = 1.0                    # optional, default 1

Here: the schema, its checks and loading (tomllib); :mod:`.writer` writes the file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pihr.clients.calibration.checks import (
    CalibrationError,
    Problems,
    check_numbers,
    is_number,
    raise_problems,
    read_toml,
)
from pihr.clients.trackers.transform import Rigid

ROLES = ("hand", "prop")
ORTHONORMAL_TOL = 1e-6
"""``table_from_tracking.rotation`` must satisfy ``max |R·Rᵀ − I| ≤`` this (and ``det R = +1``)."""
TRANSFORM_KEY = "table_from_tracking"


@dataclass(frozen=True)
class Device:
    serial: str
    role: str
    """``"hand"`` or ``"prop"``."""
    user: str | None = None
    """The user whose hand this is (role ``hand``)."""
    prop: str | None = None
    """The scene's prop id (role ``prop``)."""


@dataclass
class Roles:
    devices: dict[str, Device]
    """By serial, in file order."""
    transform: Rigid | None
    """Tracking space → table frame; ``None`` only when loaded with ``require_transform=False``
    from a file without ``[table_from_tracking]``."""
    source: str = field(default="<roles>", compare=False)

    def to_table(self, device_id: str, position) -> tuple[float, float, float]:
        """A tracking-space position (metres) of a listed device, in the table frame.

        Raises KeyError for a device the file does not list (a base station, a controller: skip
        it) and CalibrationError when the file has no transform."""
        if device_id not in self.devices:
            raise KeyError(f"{self.source}: device {device_id!r} is not listed in [[devices]]")
        if self.transform is None:
            raise CalibrationError(f"{self.source}: {TRANSFORM_KEY}: missing (run `pihr calibrate`)")
        p = np.asarray(position, dtype=float)
        if p.shape != (3,):
            raise ValueError(f"position must be 3 numbers, got shape {p.shape}")
        x, y, z = self.transform.apply(p)
        return float(x), float(y), float(z)

    def hand_serial(self, user: str) -> str:
        """The serial of ``user``'s hand tracker (KeyError when there is none)."""
        for d in self.devices.values():
            if d.role == "hand" and d.user == user:
                return d.serial
        raise KeyError(f"{self.source}: no hand tracker for user {user!r}")

    def hand_serials(self) -> dict[str, str]:
        """``{user: serial}`` of every hand tracker."""
        return {d.user: d.serial for d in self.devices.values() if d.role == "hand"}

    def prop_serials(self) -> dict[str, str]:
        """``{serial: prop id}`` of every prop tracker."""
        return {d.serial: d.prop for d in self.devices.values() if d.role == "prop"}

    def prop_of(self, serial: str) -> str | None:
        """The prop a tracker is on, or None (a hand, or a device the file does not list)."""
        d = self.devices.get(serial)
        return d.prop if d is not None and d.role == "prop" else None


def _check_transform(t: object, errs: Problems) -> Rigid | None:
    key = TRANSFORM_KEY
    if not isinstance(t, dict):
        errs.append((key, "must be a table with rotation, translation and (optional) scale"))
        return None
    for k in t:
        if k not in ("rotation", "translation", "scale"):
            errs.append((f"{key}.{k}", "unknown key (expected rotation, translation, scale)"))
    n0 = len(errs)
    rot = tr = None
    scale = 1.0
    if "rotation" not in t:
        errs.append((f"{key}.rotation", "missing (3 rows of 3 numbers)"))
    else:
        rot = check_numbers(t["rotation"], (3, 3), f"{key}.rotation", errs)
    if "translation" not in t:
        errs.append((f"{key}.translation", "missing (3 numbers, metres)"))
    else:
        tr = check_numbers(t["translation"], (3,), f"{key}.translation", errs)
    if "scale" in t:
        s = t["scale"]
        if not is_number(s):
            errs.append((f"{key}.scale", f"expected a number, got {s!r}"))
        elif not math.isfinite(s):
            errs.append((f"{key}.scale", f"non-finite number {s!r}"))
        elif s <= 0:
            errs.append((f"{key}.scale", f"must be positive, got {s!r}"))
        else:
            scale = float(s)
    if rot is not None:
        dev = float(np.max(np.abs(rot @ rot.T - np.eye(3))))
        if dev > ORTHONORMAL_TOL:
            errs.append((f"{key}.rotation", f"not orthonormal: max |R·Rᵀ − I| = {dev:.3g} > {ORTHONORMAL_TOL:g} "
                                            "(a uniform scale goes in scale)"))
        elif np.linalg.det(rot) < 0:
            errs.append((f"{key}.rotation", "a reflection (determinant −1), not a rotation: check the axis signs"))
    if len(errs) > n0 or rot is None or tr is None:
        return None
    return Rigid(rot, tr, scale)


def _check_device(d: object, i: int, where: dict[str, int], hand_of: dict[str, int], prop_of: dict[str, int],
                  errs: Problems) -> Device | None:
    """``devices[i]`` as a Device, or None with its problems in ``errs``. ``where``, ``hand_of``
    and ``prop_of`` (serial, user, prop → index) catch what is listed twice."""
    k = f"devices[{i}]"
    if not isinstance(d, dict):
        errs.append((k, "must be a table (serial, role, and user or prop)"))
        return None
    ok = True
    serial = d.get("serial")
    if serial is None:
        errs.append((f"{k}.serial", "missing (the tracker's serial number, e.g. \"LHR-1234ABCD\")"))
        ok = False
    elif not isinstance(serial, str) or not serial.strip():
        errs.append((f"{k}.serial", f"must be a non-empty string, got {serial!r}"))
        ok = False
    elif serial in where:
        errs.append((f"{k}.serial", f"serial {serial!r} is listed twice (also devices[{where[serial]}])"))
        ok = False
    else:
        where[serial] = i
    role = d.get("role")
    allowed = {"serial", "role"}
    if role is None:
        errs.append((f"{k}.role", f"missing (one of {', '.join(ROLES)})"))
        ok = False
    elif role not in ROLES:
        errs.append((f"{k}.role", f"unknown role {role!r} (expected one of {', '.join(ROLES)})"))
        ok = False
    else:
        ref = "user" if role == "hand" else "prop"
        allowed.add(ref)
        seen = hand_of if role == "hand" else prop_of
        v = d.get(ref)
        if v is None:
            errs.append((f"{k}.{ref}", f"missing: a {role} tracker needs its {ref} id"))
            ok = False
        elif not isinstance(v, str) or not v.strip():
            errs.append((f"{k}.{ref}", f"must be a non-empty string, got {v!r}"))
            ok = False
        elif v in seen:
            what = f"user {v!r} has a hand tracker already" if role == "hand" else \
                f"prop {v!r} has a tracker already"
            errs.append((f"{k}.{ref}", f"{what} (devices[{seen[v]}])"))
            ok = False
        else:
            seen[v] = i
    for extra in d:
        if extra not in allowed:
            hint = f"not a key of a {role} device" if role in ROLES else "unknown key"
            errs.append((f"{k}.{extra}", f"{hint} (expected {', '.join(sorted(allowed))})"))
            ok = False
    return Device(serial, role, d.get("user"), d.get("prop")) if ok else None


def parse_roles(data: dict, source: str = "<roles>", require_transform: bool = True) -> Roles:
    """Check a parsed roles file (see the module's doc); raise CalibrationError with every problem."""
    errs: Problems = []
    for k in data:
        if k not in ("devices", TRANSFORM_KEY):
            errs.append((k, f"unknown key (expected devices, {TRANSFORM_KEY})"))
    raw = data.get("devices")
    if raw is None:
        errs.append(("devices", "missing: list the trackers as [[devices]] tables"))
        raw = []
    elif not isinstance(raw, list):
        errs.append(("devices", "must be an array of tables ([[devices]])"))
        raw = []
    devices: dict[str, Device] = {}
    where: dict[str, int] = {}
    hand_of: dict[str, int] = {}
    prop_of: dict[str, int] = {}
    for i, d in enumerate(raw):
        device = _check_device(d, i, where, hand_of, prop_of, errs)
        if device is not None:
            devices[device.serial] = device
    transform = None
    if TRANSFORM_KEY in data:
        transform = _check_transform(data[TRANSFORM_KEY], errs)
    elif require_transform:
        errs.append((TRANSFORM_KEY, "missing: run `pihr calibrate`, or start from "
                                    "config/trackers/example-roles.toml"))
    raise_problems(source, errs)
    return Roles(devices, transform, source)


def load_roles(path: str | Path, require_transform: bool = True) -> Roles:
    """Read and check a roles file; raise CalibrationError (``FILE: KEY: PROBLEM`` lines)."""
    path = Path(path)
    return parse_roles(read_toml(path), str(path), require_transform)
