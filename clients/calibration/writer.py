"""Writing roles files with tomli-w: a whole file, or a new calibration into an existing one.

tomli-w writes data, not comments. So that the comments of a hand-written roles file survive
``pihr calibrate``, :func:`update_transform` keeps the text before the file's last
``[table_from_tracking]`` header as it is and replaces only what follows it (the table, its own
comments included), as the example file asks: keep that table last. Any other layout (the
table not last, inline, dotted keys) is rewritten whole from its data, and its comments are lost.
Either way the new text is loaded back and checked before it replaces the file.
"""

from __future__ import annotations

import os
import tempfile
import tomllib
from pathlib import Path
from typing import Iterable

import tomli_w

from pihr.clients.calibration.checks import CalibrationError, read_text
from pihr.clients.calibration.roles import TRANSFORM_KEY, Device, Roles, load_roles, parse_roles
from pihr.clients.trackers.transform import Rigid

FILE_COMMENT = ("# pihr tracker roles: which tracker is whose hand or which prop, and the transform\n"
                "# from tracking space to the table frame (see clients/calibration/roles.py).\n")
FORMULA = "table = scale · rotation @ tracking + translation (metres; rotation rows)"


def _comment_lines(comments: Iterable[str]) -> str:
    return "".join(f"# {ln}\n" if ln else "#\n" for c in comments for ln in (c.splitlines() or [""]))


def transform_toml(t: Rigid, comments: Iterable[str] = ()) -> str:
    """The ``[table_from_tracking]`` table of ``t``; ``comments`` open it."""
    header, body = tomli_w.dumps({TRANSFORM_KEY: t.to_dict()}).split("\n", 1)
    return f"{header}\n{_comment_lines([*comments, FORMULA])}{body}"


def _device_toml(d: Device) -> str:
    ref = ("user", d.user) if d.role == "hand" else ("prop", d.prop)
    # a [[devices]] table each, as the example file has them (tomli-w would inline short ones)
    return "[[devices]]\n" + tomli_w.dumps({"serial": d.serial, "role": d.role, ref[0]: ref[1]})


def roles_to_toml(roles: Roles, comments: Iterable[str] = ()) -> str:
    """The text of a roles file for ``roles`` (``comments`` go into [table_from_tracking])."""
    parts = [FILE_COMMENT]
    if not roles.devices:
        parts.append(tomli_w.dumps({"devices": []}))
    parts += [_device_toml(d) for d in roles.devices.values()]
    if roles.transform is not None:
        parts.append(transform_toml(roles.transform, comments))
    return "\n".join(parts)


def _write_atomic(path: Path, text: str) -> None:
    """Replace ``path`` by ``text`` in one step (a crash leaves the old file), keeping its mode."""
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


def _head(text: str) -> str:
    """The text before the last ``[table_from_tracking]`` header line, or all of it (and a blank
    line) when there is none: what :func:`update_transform` keeps."""
    lines = text.splitlines(keepends=True)
    starts = [i for i, ln in enumerate(lines) if ln.split("#", 1)[0].strip() == f"[{TRANSFORM_KEY}]"]
    return "".join(lines[:starts[-1]]) if starts else text.rstrip() + "\n\n"


def _holds(text: str, roles: Roles) -> bool:
    """Whether ``text`` is a roles file with exactly ``roles``."""
    try:
        return parse_roles(tomllib.loads(text), roles.source) == roles
    except (tomllib.TOMLDecodeError, CalibrationError):
        return False


def update_transform(path: str | Path, transform: Rigid, comments: Iterable[str] = ()) -> Roles:
    """Put ``transform`` into the roles file at ``path`` as its [table_from_tracking], keeping its
    devices, and its comments when the table is last (see the module's doc). Returns the roles as
    written."""
    path = Path(path)
    roles = Roles(load_roles(path, require_transform=False).devices, transform, str(path))
    new = _head(read_text(path)) + transform_toml(transform, comments)
    if not _holds(new, roles):  # the table is not last, or not a [table_from_tracking] section
        new = roles_to_toml(roles, comments)  # the file's comments are not kept
    _write_atomic(path, new)
    return roles
