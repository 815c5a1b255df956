"""The error of the calibration files and the checks the roles and points files share.

Every problem is one ``FILE: KEY: PROBLEM`` line of a :class:`CalibrationError`, so that a bad
file is reported to the user in full, never as a traceback.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np

Problems = list[tuple[str, str]]
"""``(key, problem)`` pairs, gathered so that one run reports every problem of a file."""


class CalibrationError(ValueError):
    """A bad roles or points file, or a calibration that cannot be fitted. The message is one
    ``FILE: KEY: PROBLEM`` line per problem."""


def raise_problems(source: str | Path, errs: Problems) -> None:
    """Raise a CalibrationError with one ``source: key: problem`` line each, if there are any."""
    if errs:
        raise CalibrationError("\n".join(f"{source}: {k}: {p}" for k, p in errs))


def is_number(v: object) -> bool:
    """An int or float of TOML (``bool`` is an int in Python, not a number here)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def check_numbers(v: object, shape: tuple[int, ...], key: str, errs: Problems) -> np.ndarray | None:
    """``v`` as a float array of ``shape`` (nested lists of finite numbers), else problems in ``errs``."""
    def describe(n: tuple[int, ...]) -> str:
        return " × ".join(str(s) for s in n)

    def walk(x: object, depth: int, k: str) -> bool:
        if depth == len(shape):
            if not is_number(x):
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


def read_text(path: Path) -> str:
    """The UTF-8 text of ``path``; a missing or binary file is a CalibrationError."""
    try:
        return path.read_text(encoding="utf-8")
    except OSError as e:
        raise CalibrationError(f"{path}: cannot read: {e.strerror or e}") from None
    except UnicodeDecodeError as e:
        raise CalibrationError(f"{path}: not a UTF-8 text file (byte {e.start})") from None


def read_toml(path: Path) -> dict:
    """``path`` parsed by tomllib; a file that is not TOML is a CalibrationError."""
    text = read_text(path)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise CalibrationError(f"{path}: not valid TOML: {e}") from None
