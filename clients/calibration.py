"""Tracker roles and the calibration from tracking space to the table frame.

A **roles file** (TOML) says which tracker (by serial number, the device id of
:mod:`clients.trackers`) is whose hand or which prop, and holds the transform from the tracking
space (OpenVR: right-handed, ``+y`` up, ``-z`` forward) to the table frame of the protocol
(metres, origin at a table corner, ``x`` right, ``y`` away from the user, ``z`` up)::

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

``pihr calibrate --roles FILE --points POINTS`` fits ``table_from_tracking`` to recorded pairs
(a tracker held on known table points) and writes it into the roles file (:func:`main`).

Errors are ``FILE: KEY: PROBLEM`` lines in a :class:`CalibrationError`. numpy and the standard
library only (this module is part of the clients, which never import the server).
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import re
import sys
import tempfile
import tomllib
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from pihr.clients.trackers.transform import Rigid, fit_rigid

__all__ = [
    "CalibrationError",
    "Device",
    "Roles",
    "ROLES",
    "calibrate",
    "load_points",
    "load_roles",
    "parse_roles",
    "roles_to_toml",
    "update_transform",
    "write_roles",
    "add_arguments",
    "run",
    "main",
]

ROLES = ("hand", "prop")
ORTHONORMAL_TOL = 1e-6
"""``table_from_tracking.rotation`` must satisfy ``max |R·Rᵀ − I| ≤`` this (and ``det R = +1``)."""
DEFAULT_MAX_RESIDUAL_MM = 5.0
"""``pihr calibrate`` exits 1 (and writes nothing, unless ``--force``) above this RMS residual."""
TRANSFORM_KEY = "table_from_tracking"


class CalibrationError(ValueError):
    """A bad roles or points file, or a calibration that cannot be fitted. The message is one
    ``FILE: KEY: PROBLEM`` line per problem."""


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


# ----------------------------------------------------------------------------------------------
# reading and checking


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_numbers(v, shape: tuple[int, ...], key: str, errs: list) -> np.ndarray | None:
    """``v`` as a float array of ``shape`` (nested lists of finite numbers), else an error."""
    def describe(n):
        return " × ".join(str(s) for s in n)

    def walk(x, depth, k):
        if depth == len(shape):
            if not _is_number(x):
                errs.append((k, f"expected a number, got {x!r}"))
                return False
            if not math.isfinite(x):
                errs.append((k, f"non-finite number {x!r}"))
                return False
            return True
        if not isinstance(x, list) or len(x) != shape[depth]:
            what = "a list" if not isinstance(x, list) else f"a list of {len(x)}"
            want = f"{describe(shape[depth:])} numbers" if len(shape) - depth == 1 else \
                f"{shape[depth]} rows of {describe(shape[depth + 1:])} numbers"
            errs.append((k, f"expected {want}, got {what}"))
            return False
        return all([walk(e, depth + 1, f"{k}[{i}]") for i, e in enumerate(x)])

    return np.array(v, dtype=float) if walk(v, 0, key) else None


def _check_transform(t, errs: list) -> Rigid | None:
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
        rot = _check_numbers(t["rotation"], (3, 3), f"{key}.rotation", errs)
    if "translation" not in t:
        errs.append((f"{key}.translation", "missing (3 numbers, metres)"))
    else:
        tr = _check_numbers(t["translation"], (3,), f"{key}.translation", errs)
    if "scale" in t:
        s = t["scale"]
        if not _is_number(s):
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


def parse_roles(data: dict, source: str = "<roles>", require_transform: bool = True) -> Roles:
    """Check a parsed roles file (see the module's doc); raise CalibrationError with every problem."""
    errs: list[tuple[str, str]] = []
    for k in data:
        if k not in ("devices", TRANSFORM_KEY):
            errs.append((k, f"unknown key (expected devices, {TRANSFORM_KEY})"))
    raw = data.get("devices")
    devices: dict[str, Device] = {}
    if raw is None:
        errs.append(("devices", "missing: list the trackers as [[devices]] tables"))
        raw = []
    elif not isinstance(raw, list):
        errs.append(("devices", "must be an array of tables ([[devices]])"))
        raw = []
    where: dict[str, int] = {}
    hand_of: dict[str, int] = {}
    prop_of: dict[str, int] = {}
    for i, d in enumerate(raw):
        k = f"devices[{i}]"
        if not isinstance(d, dict):
            errs.append((k, "must be a table (serial, role, and user or prop)"))
            continue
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
        if ok:
            devices[serial] = Device(serial, role, d.get("user"), d.get("prop"))
    transform = None
    if TRANSFORM_KEY in data:
        transform = _check_transform(data[TRANSFORM_KEY], errs)
    elif require_transform:
        errs.append((TRANSFORM_KEY, "missing: run `pihr calibrate`, or start from "
                                    "config/trackers/example-roles.toml"))
    if errs:
        raise CalibrationError("\n".join(f"{source}: {k}: {p}" for k, p in errs))
    return Roles(devices, transform, source)


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except OSError as e:
        raise CalibrationError(f"{path}: cannot read: {e.strerror or e}") from None
    except UnicodeDecodeError as e:
        raise CalibrationError(f"{path}: not a UTF-8 text file (byte {e.start})") from None


def _read_toml(path: Path) -> dict:
    text = _read_text(path)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise CalibrationError(f"{path}: not valid TOML: {e}") from None


def load_roles(path: str | Path, require_transform: bool = True) -> Roles:
    """Read and check a roles file; raise CalibrationError (``FILE: KEY: PROBLEM`` lines)."""
    path = Path(path)
    return parse_roles(_read_toml(path), str(path), require_transform)


# ----------------------------------------------------------------------------------------------
# writing


def _toml_str(s: str) -> str:
    out = ['"']
    for ch in s:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _toml_float(v: float) -> str:
    return repr(float(v))  # shortest round-trip form; valid TOML for finite numbers


def _transform_toml(t: Rigid, comments: Iterable[str] = ()) -> str:
    lines = [f"[{TRANSFORM_KEY}]"]
    lines += [f"# {c}" if c else "#" for c in comments]
    lines.append("# table = scale · rotation @ tracking + translation (metres; rotation rows)")
    lines.append("rotation = [")
    lines += [f"    [{', '.join(_toml_float(v) for v in row)}]," for row in t.rotation]
    lines.append("]")
    lines.append(f"translation = [{', '.join(_toml_float(v) for v in t.translation)}]")
    lines.append(f"scale = {_toml_float(t.scale)}")
    return "\n".join(lines) + "\n"


def roles_to_toml(roles: Roles, comments: Iterable[str] = ()) -> str:
    """The text of a roles file for ``roles`` (``comments`` go into [table_from_tracking])."""
    parts = ["# pihr tracker roles: which tracker is whose hand or which prop, and the transform\n"
             "# from tracking space to the table frame (see clients/calibration.py).\n"]
    if not roles.devices:
        parts.append("devices = []\n")
    for d in roles.devices.values():
        ref = ("user", d.user) if d.role == "hand" else ("prop", d.prop)
        parts.append(f"[[devices]]\nserial = {_toml_str(d.serial)}\nrole = {_toml_str(d.role)}\n"
                     f"{ref[0]} = {_toml_str(ref[1])}\n")
    if roles.transform is not None:
        parts.append(_transform_toml(roles.transform, comments))
    return "\n".join(parts)


def _write_atomic(path: Path, text: str) -> None:
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent or ".")
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
        if path.exists():
            os.chmod(tmp, path.stat().st_mode & 0o7777)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def write_roles(path: str | Path, roles: Roles, comments: Iterable[str] = ()) -> None:
    """Write ``roles`` to ``path`` (the whole file, replaced atomically)."""
    _write_atomic(Path(path), roles_to_toml(roles, comments))


_HEADER = re.compile(r"^[ \t]*\[\[?[ \t]*([A-Za-z0-9_.\-\"' \t]+?)[ \t]*\]\]?[ \t]*(#.*)?$")


def update_transform(path: str | Path, transform: Rigid, comments: Iterable[str] = ()) -> Roles:
    """Put ``transform`` into the roles file at ``path`` as its [table_from_tracking], keeping the
    rest of the file (devices, comments) as it is; the section's own body, comments included,
    is replaced. When the file's layout defeats that (an inline or dotted-key table), the whole
    file is rewritten by :func:`write_roles`. Returns the roles as written."""
    path = Path(path)
    old = load_roles(path, require_transform=False)
    text = path.read_text(encoding="utf-8")
    section = _transform_toml(transform, comments)
    lines = text.splitlines(keepends=True)
    start = next((i for i, ln in enumerate(lines)
                  if (m := _HEADER.match(ln.rstrip("\r\n"))) and m.group(1).strip() == TRANSFORM_KEY
                  and not ln.lstrip().startswith("[[")), None)
    if start is None:
        new = text + ("" if text.endswith("\n") or not text else "\n") + ("\n" if text.strip() else "") + section
    else:
        end = next((i for i in range(start + 1, len(lines)) if _HEADER.match(lines[i].rstrip("\r\n"))), len(lines))
        if end < len(lines):  # comments and blank lines just above the next header belong to it
            while end > start + 1 and (not lines[end - 1].strip() or lines[end - 1].lstrip().startswith("#")):
                end -= 1
        tail = lines[end:]
        new = "".join(lines[:start]) + section + ("\n" if tail else "") + "".join(tail)
    expected = Roles(old.devices, transform, str(path))
    try:
        ok = parse_roles(tomllib.loads(new), str(path)) == expected
    except (tomllib.TOMLDecodeError, CalibrationError):
        ok = False
    if ok:
        _write_atomic(path, new)
    else:
        write_roles(path, expected, comments)
    return expected


# ----------------------------------------------------------------------------------------------
# calibration


def calibrate(recorded: Sequence[tuple[Sequence[float], Sequence[float]]], scale: bool = False
              ) -> tuple[Rigid, float, np.ndarray]:
    """Fit ``table_from_tracking`` to recorded ``(tracking_xyz, table_xyz)`` pairs (metres).

    Returns the transform, the RMS residual (m) and each pair's residual distance ``(N,)`` (m).
    Rigid (scale 1) unless ``scale``. Raises ValueError for fewer than 3 pairs or collinear
    tracking points."""
    if len(recorded) < 3:
        raise ValueError(f"too few points: {len(recorded)}, need at least 3 that are not collinear")
    src = np.array([p[0] for p in recorded], dtype=float)
    dst = np.array([p[1] for p in recorded], dtype=float)
    if src.shape != (len(recorded), 3) or dst.shape != src.shape:
        raise ValueError("each recorded pair is (tracking x, y, z), (table x, y, z)")
    fit, rms = fit_rigid(src, dst, scale=scale)
    per_point = np.linalg.norm(dst - fit.apply(src), axis=1)
    return fit, rms, per_point


_POINTS_HELP = "tracking x, y, z, table x, y, z"


def _number(cell: str, where: str) -> float:
    try:
        v = float(cell)
    except ValueError:
        raise CalibrationError(f"{where}: {cell.strip()!r} is not a number") from None
    if not math.isfinite(v):
        raise CalibrationError(f"{where}: non-finite number {cell.strip()!r}")
    return v


def _load_points_csv(path: Path, text: str) -> list[tuple[tuple, tuple]]:
    out = []
    first = True
    for lineno, row in enumerate(csv.reader(text.splitlines()), start=1):
        cells = [c.strip() for c in row]
        if not any(cells) or cells[0].startswith("#"):
            continue
        where = f"{path}: line {lineno}"
        if first:
            first = False
            def numeric(c):
                try:
                    float(c)
                    return True
                except ValueError:
                    return False
            if not any(numeric(c) for c in cells):
                continue  # a header row
        if len(cells) != 6:
            raise CalibrationError(f"{where}: expected 6 numbers ({_POINTS_HELP}), got {len(cells)}")
        v = [_number(c, where) for c in cells]
        out.append((tuple(v[:3]), tuple(v[3:])))
    return out


def _load_points_toml(path: Path) -> list[tuple[tuple, tuple]]:
    data = _read_toml(path)
    errs: list = []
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
                vals.append(_check_numbers(p[key], (3,), f"{k}.{key}", errs))
        if len(vals) == 2 and vals[0] is not None and vals[1] is not None:
            out.append((tuple(vals[0].tolist()), tuple(vals[1].tolist())))
    if errs:
        raise CalibrationError("\n".join(f"{path}: {k}: {p}" for k, p in errs))
    return out


def load_points(path: str | Path) -> list[tuple[tuple, tuple]]:
    """Recorded pairs from a CSV (6 numbers a row: tracking x, y, z, table x, y, z; an optional
    header row; ``#`` comments) or a TOML file (``.toml``: ``[[points]] tracking = [...]
    table = [...]``). At least 3 pairs; raise CalibrationError otherwise."""
    path = Path(path)
    if path.suffix.lower() == ".toml":
        pts = _load_points_toml(path)
    else:
        pts = _load_points_csv(path, _read_text(path))
    if len(pts) < 3:
        raise CalibrationError(f"{path}: {len(pts)} point{'s' if len(pts) != 1 else ''}, need at least 3 "
                               f"rows ({_POINTS_HELP}) not on one line")
    return pts


# ----------------------------------------------------------------------------------------------
# pihr calibrate


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``pihr calibrate`` (for the main CLI: ``add_arguments(sub.add_parser(...))``,
    ``set_defaults(func=run)``)."""
    parser.description = ("Fit the transform from tracking space to the table frame to recorded point "
                          "pairs and write it into the roles file's [table_from_tracking].")
    parser.add_argument("--roles", type=Path, required=True,
                        help="roles file (TOML), updated in place with the fitted transform")
    parser.add_argument("--points", type=Path, required=True,
                        help=f"recorded pairs, CSV ({_POINTS_HELP} per row, metres) or TOML "
                             "([[points]] tracking = [...] table = [...]); at least 3")
    parser.add_argument("--max-residual", type=float, default=DEFAULT_MAX_RESIDUAL_MM, metavar="MM",
                        help=f"RMS residual (mm) above which to warn, exit 1 and write nothing "
                             f"(default {DEFAULT_MAX_RESIDUAL_MM:g})")
    parser.add_argument("--scale", action="store_true", help="also fit a uniform scale (default: rigid)")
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

    rms_mm = rms * 1e3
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
    print(f"RMS residual {rms_mm:.2f} mm (limit {args.max_residual:g} mm); per point:")
    for i, ((trk, tab), r) in enumerate(zip(pts, per_point), start=1):
        mark = "  <- largest" if i - 1 == worst and len(pts) > 1 else ""
        print(f"  {i:>3}: {r * 1e3:8.2f} mm   tracking {_fmt(trk)} → table {_fmt(tab)}{mark}")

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
    from pihr.clients.record_points import load_table_points, record, write_points
    from pihr.clients.trackers.base import TrackerError
    from pihr.clients.trackers.openvr_backend import OpenVRBackend

    if args.table_points is None:
        return _err("--record needs --table-points CSV (the known table points, x, y, z per row)")
    try:
        points = load_table_points(args.table_points)
        backend = OpenVRBackend()
    except (ValueError, TrackerError) as e:
        return _err(str(e))

    def ready(i, p):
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
    write_points(args.points, got)
    print(f"wrote {args.points}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="pihr calibrate")
    add_arguments(parser)
    try:
        args = parser.parse_args(sys.argv[1:] if argv is None else list(argv))
    except SystemExit as e:  # argparse has printed its usage line and error
        return int(e.code) if isinstance(e.code, int) else 2
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
