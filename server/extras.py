"""The optional parts of the install: a command that needs an extra says in one line which."""

from __future__ import annotations

import importlib.util

EXTRAS = {"study": ("pandas", "pingouin", "matplotlib"), "tracker": ("openvr",), "tls": ("cryptography",),
          "fast": ("numba",), "cluster": ("dask",)}
"""Each extra of pyproject.toml and the modules a command needs it for (``fast``: none needs it; the
engine's kernels use it when it is there and asked for, server/engine/kernels.py)."""


def missing(extra: str) -> list[str]:
    """The modules of ``extra`` that are not installed."""
    return [m for m in EXTRAS[extra] if importlib.util.find_spec(m) is None]


def require(extra: str, command: str) -> None:
    """Exit with one line naming the pip command when ``extra`` is not installed."""
    gone = missing(extra)
    if gone:
        raise SystemExit(f"pihr {command}: needs the {extra} extra ({', '.join(gone)} missing): "
                         f"pip install 'pihr[{extra}]'")
